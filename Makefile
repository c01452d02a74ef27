# One-command use: `make run` (the demo) and `make test` (the fast test suite).
# Both set up the virtual environment first when it is missing or out of date (see `setup`).

VENV   ?= .venv
PYTHON ?= python3
VENV_ABS := $(abspath $(VENV))
PY     := $(VENV_ABS)/bin/python

# Every target runs with DDS confined to loopback (config/dds/fastdds_loopback.xml) and with the
# venv as the ament prefix (the ros wheels install there; nothing needs to be sourced).
export ROS_AUTOMATIC_DISCOVERY_RANGE := SYSTEM_DEFAULT
export FASTRTPS_DEFAULT_PROFILES_FILE := $(CURDIR)/config/dds/fastdds_loopback.xml
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
export RCI_DRIVER_LOOPBACK_ONLY := 1
export AMENT_PREFIX_PATH := $(VENV_ABS)

PIP := $(PY) -m pip --disable-pip-version-check
MSGS_SOURCES := $(wildcard rci_msgs/msg/*.msg rci_msgs/srv/*.srv rci_msgs/action/*.action) \
	rci_msgs/msg rci_msgs/srv rci_msgs/action \
	rci_msgs/CMakeLists.txt rci_msgs/package.xml rci_msgs/pyproject.toml

.PHONY: run test setup lint soak clean-venv

run: setup
	$(PY) -m rci_driver.demo

test: setup
	$(PY) -m pytest -q --reruns 2 --reruns-delay 1 -m "not slow" test

# Stamps in the venv make a no-op setup take well under a second; each step reruns only when
# its inputs change.
setup: $(VENV_ABS)/.stamp-package $(VENV_ABS)/.stamp-tf2_msgs $(VENV_ABS)/.stamp-control_msgs

$(PY):
	$(PYTHON) -m venv $(VENV_ABS)

$(VENV_ABS)/.stamp-requirements: requirements.txt | $(PY)
	$(PIP) install -q -r requirements.txt
	touch $@

# rci_msgs: an ament_cmake interface package built by scikit-build-core against the wheels.
# The CMake build folder lives in the venv so that changing one interface rebuilds little.
$(VENV_ABS)/.stamp-rci_msgs: $(VENV_ABS)/.stamp-requirements $(MSGS_SOURCES)
	$(PIP) install -q --no-build-isolation -C build-dir=$(VENV_ABS)/build/rci_msgs ./rci_msgs
	touch $@

# tf2_msgs (TFMessage, upstream fields): built only where the environment has none (the PyPI
# wheels); a tf2_msgs of the system is used as it is. Ours (pip name ros-tf2-msgs-subset) is
# rebuilt when its sources change.
TF2_MSGS_SOURCES := $(wildcard interfaces/tf2_msgs/msg/*.msg) interfaces/tf2_msgs/CMakeLists.txt \
	interfaces/tf2_msgs/package.xml interfaces/tf2_msgs/pyproject.toml
$(VENV_ABS)/.stamp-tf2_msgs: $(VENV_ABS)/.stamp-requirements $(TF2_MSGS_SOURCES)
	@if $(PY) -c "import tf2_msgs" 2>/dev/null && ! $(PIP) show -q ros-tf2-msgs-subset >/dev/null 2>&1; \
	then echo "tf2_msgs: the system's is used"; \
	else $(PIP) install -q --no-build-isolation -C build-dir=$(VENV_ABS)/build/tf2_msgs ./interfaces/tf2_msgs; fi
	touch $@

# control_msgs (FollowJointTrajectory, JointTolerance, JointComponentTolerance; 5.8.0 fields):
# built only where the environment has none (the PyPI wheels), like tf2_msgs above. Ours (pip
# name ros-control-msgs-subset) is rebuilt when its sources change.
CONTROL_MSGS_SOURCES := $(wildcard interfaces/control_msgs/msg/*.msg interfaces/control_msgs/action/*.action) \
	interfaces/control_msgs/CMakeLists.txt interfaces/control_msgs/package.xml \
	interfaces/control_msgs/pyproject.toml
$(VENV_ABS)/.stamp-control_msgs: $(VENV_ABS)/.stamp-requirements $(CONTROL_MSGS_SOURCES)
	@if $(PY) -c "import control_msgs" 2>/dev/null && ! $(PIP) show -q ros-control-msgs-subset >/dev/null 2>&1; \
	then echo "control_msgs: the system's is used"; \
	else $(PIP) install -q --no-build-isolation -C build-dir=$(VENV_ABS)/build/control_msgs ./interfaces/control_msgs; fi
	touch $@

# rci_driver itself, editable (code changes need no reinstall; entry points do). pip's editable
# install skips data_files, so add the ament index entries by hand, as links into the source tree:
# get_package_share_directory("rci_driver") then finds package.xml and config/.
$(VENV_ABS)/.stamp-package: $(VENV_ABS)/.stamp-rci_msgs setup.py setup.cfg package.xml
	$(PIP) install -q --no-deps -e .
	mkdir -p $(VENV_ABS)/share/ament_index/resource_index/packages $(VENV_ABS)/share/rci_driver
	ln -sfn $(CURDIR)/resource/rci_driver $(VENV_ABS)/share/ament_index/resource_index/packages/rci_driver
	ln -sfn $(CURDIR)/package.xml $(VENV_ABS)/share/rci_driver/package.xml
	ln -sfn $(CURDIR)/config $(VENV_ABS)/share/rci_driver/config
	touch $@

lint: setup
	$(VENV_ABS)/bin/ruff check .

# Long-running soak (bench/soak.py, not part of `make test`): 30 min of motion with random faults,
# then a table of faults, outcomes, recoveries and recorded vs sent states.
# Shorter: make soak SOAK_ARGS="--minutes 3"
soak: setup
	@if [ -f bench/soak.py ]; then $(PY) bench/soak.py $(SOAK_ARGS); \
	else echo "soak: bench/soak.py does not exist yet" >&2; exit 1; fi

clean-venv:
	rm -rf $(VENV_ABS)
