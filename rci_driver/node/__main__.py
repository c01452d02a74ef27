"""Entry point: `ros2 run rci_driver driver` / `python -m rci_driver.node [--ros-args ...]`.

Declares every parameter (defaults from config/driver.yaml, then each plugin's own), checks them,
connects, and spins a SingleThreadedExecutor (blocking work is offloaded to threads; the
EventsExecutor of this rclpy did not run action goals). Exit status: 0 after a normal shutdown,
2 for a bad parameter, 1 when the robot cannot be reached.
"""

from __future__ import annotations

import signal
import sys
import threading

import rclpy
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from rci_driver.controllers.registry import discover
from rci_driver.errors import ArgumentError, RciError
from rci_driver.node import params as P
from rci_driver.node.description import PARAMETER as DESCRIPTION
from rci_driver.node.recording_bridge import SessionLog
from rci_driver.scheduling import gc_settled
from rci_driver.spec import load_spec

SPIN_TIMEOUT = 0.25  # s: how soon the spin loop sees a shutdown signal (each timeout costs an
# iteration of the executor, ~1.4 ms of Python over the node's entities with the GIL held)


def declare(node: Node) -> tuple[dict, dict, dict]:
    """(checked config, plugins, {plugin: checked parameters}); ConfigError on a bad value."""
    defaults = P.load_defaults()
    desc = {n: r.description for n, r in P.SCHEMA.items()}
    any_type = {}
    for name, value in defaults.items():
        if name.startswith(P.CONTROLLER_PREFIX):
            continue
        any_type[name] = _declare(node, name, value, desc.get(name, ""))
    values = {n: node.get_parameter(n).value for n in any_type}
    cfg = P.check(values)
    spec = load_spec(cfg["robot_model"])
    plugins, problems = discover()
    for name, why in problems.items():
        node.get_logger().error(f"controller plugin {name} not loaded: {why}")
    plugin_params = {}
    for name, info in plugins.items():
        raw = {}
        for pname, ps in info.cls.parameters.items():
            full = f"{P.CONTROLLER_PREFIX}{name}.{pname}"
            default = defaults.get(full, ps.default_for(spec))
            _declare(node, full, default, ps.describe(spec))
            raw[pname] = node.get_parameter(full).value
        try:
            plugin_params[name] = info.cls.check_parameters(spec, raw, f"controllers.{name}.")
        except ArgumentError as e:
            raise P.ConfigError(f"parameter {e}") from None
    declared = set(node._parameters)
    for name in getattr(node, "_parameter_overrides", {}):
        if name not in declared and name != "use_sim_time":
            node.get_logger().warn(f"parameter {name!r} is not a parameter of rci_driver "
                                   "(ignored; see config/driver.yaml)")
    return cfg, plugins, plugin_params


def _declare(node: Node, name: str, value, description: str):
    d = ParameterDescriptor(description=description, dynamic_typing=True)
    return node.declare_parameter(name, value, d)


def controller_values(node: Node, plugins: dict):
    def values(name: str) -> dict:
        cls = plugins[name].cls
        return {p: node.get_parameter(f"{P.CONTROLLER_PREFIX}{name}.{p}").value
                for p in cls.parameters}
    return values


def on_set(node: Node, plugins: dict, driver_ref: list):
    spec_cache = {}

    def check(parameters) -> SetParametersResult:
        for p in parameters:
            try:
                if p.name in P.DYNAMIC:
                    P.check_rate(p.name, p.value)
                elif p.name.startswith(P.CONTROLLER_PREFIX):
                    plugin, _, pname = p.name[len(P.CONTROLLER_PREFIX):].partition(".")
                    if plugin not in plugins or pname not in plugins[plugin].cls.parameters:
                        raise ArgumentError(p.name, p.value, "a declared plugin parameter",
                                            problem="is unknown")
                    spec = spec_cache.setdefault("spec", driver_ref[0].spec)
                    plugins[plugin].cls.parameters[pname].check(p.name, p.value, spec)
                elif p.name == DESCRIPTION:  # the driver's own update only
                    why = (driver_ref[0].description.refusal(p.value) if driver_ref
                           else f"{p.name} is not ready")
                    if why:
                        return SetParametersResult(successful=False, reason=why)
                else:
                    return SetParametersResult(successful=False, reason=(
                        f"{p.name} takes effect at start only; restart the node to change it"))
            except ArgumentError as e:
                return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def apply(parameters) -> None:
        for p in parameters:
            if p.name in P.DYNAMIC and driver_ref:
                driver_ref[0].rates[p.name] = float(p.value)

    return check, apply


def main(args=None) -> int:
    # rclpy's own handlers would shut the context down on SIGINT/SIGTERM before the driver
    # closes: the end of the session would miss the bag and the log lines of the shutdown would
    # fail ("publisher's context is invalid"). Ours only ask the spin loop to end; the driver
    # then closes with the context still valid, and rclpy shuts down last.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = Node(P.NODE_NAME)
    log = SessionLog.install(node)  # keeps its lines for the session bag (recording_bridge)
    executor = SingleThreadedExecutor()
    driver = None
    code = 0
    try:
        cfg, plugins, plugin_params = declare(node)
        from rci_driver.node.driver import Driver

        ref: list = []
        check, apply = on_set(node, plugins, ref)
        driver = Driver(node, cfg, plugins, plugin_params, executor,
                        controller_values(node, plugins))
        ref.append(driver)
        node.add_on_set_parameters_callback(check)
        node.add_post_set_parameters_callback(apply)
        executor.add_node(node)
        gc_settled()
        log.info(f"rci_driver ready: {len(plugins)} controller plugins "
                 f"({', '.join(plugins)}); services under {node.get_fully_qualified_name()}/")
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SPIN_TIMEOUT)
        if stop.is_set():
            log.info("shutting down (signal)")
    except P.ConfigError as e:
        log.fatal(str(e))
        code = 2
    except RciError as e:
        log.fatal(f"cannot start: {e}")
        code = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if driver is not None:
            driver.close()
        executor.shutdown(0.5)
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


if __name__ == "__main__":
    sys.exit(main())
