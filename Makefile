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
.PHONY: run test test-fast setup lint soak clean-venv

run: setup
	$(PY) -m rci_driver.tools.demo

# The whole suite, no reruns: a test that fails once is a bug to fix, not to retry.
test: setup
	$(PY) -m pytest -q -p no:rerunfailures -m "not slow" test

# The unit tier for the edit loop (no sockets, no processes; about a minute at most).
test-fast: setup
	$(PY) -m pytest -q -p no:rerunfailures -m "unit and not slow" test

# Stamps in the venv make a no-op setup take well under a second; each step reruns only when
# its inputs change, prints how long it took, and the steps after the requirements run side by
# side (a sub-make with -j3: the three interface packages and this package).
STAMPS := $(addprefix $(VENV_ABS)/.stamp-,rci_msgs tf2_msgs control_msgs package)
setup:
	@$(MAKE) --no-print-directory -j3 $(STAMPS)

# $(call timed,what,command): run command, then say how long `what` took
timed = t0=$$(date +%s.%N); $(2) && echo "setup: $(1) $$(printf '%.1f' $$(echo "$$(date +%s.%N) - $$t0" | bc)) s"

$(PY):
	$(PYTHON) -m venv $(VENV_ABS)

$(VENV_ABS)/.stamp-requirements: requirements.txt | $(PY)
	@$(call timed,requirements,$(PIP) install -q -r requirements.txt)
	touch $@

# The interface packages: ament_cmake packages built by scikit-build-core against the wheels,
# only what rclpy loads (rci_msgs/cmake/from_wheels.cmake). The CMake build folders live in the
# venv so that changing one interface rebuilds little.
interface_sources = $(wildcard $(1)/msg/*.msg $(1)/srv/*.srv $(1)/action/*.action) $(1)/CMakeLists.txt \
	$(1)/package.xml $(1)/pyproject.toml rci_msgs/cmake/from_wheels.cmake
$(VENV_ABS)/.stamp-rci_msgs: $(VENV_ABS)/.stamp-requirements $(call interface_sources,rci_msgs)
	@$(call timed,rci_msgs,$(PIP) install -q --no-build-isolation -C build-dir=$(VENV_ABS)/build/rci_msgs ./rci_msgs)
	touch $@

# The tf2_msgs (TFMessage) and control_msgs (FollowJointTrajectory, JointTolerance,
# JointComponentTolerance; 5.8.0) subsets, upstream's fields so their type hashes are upstream's:
# built only where the environment has none of its own (the PyPI wheels); a system package is
# used as it is. Ours (pip name ros-<name>-subset) is rebuilt when its sources change.
define subset_package
$(VENV_ABS)/.stamp-$(1): $(VENV_ABS)/.stamp-requirements $(call interface_sources,interfaces/$(1))
	@if $(PY) -c "import $(1)" 2>/dev/null && ! $(PIP) show -q ros-$(subst _,-,$(1))-subset >/dev/null 2>&1; \
	then echo "$(1): the system's is used"; \
	else $$(call timed,$(1),$(PIP) install -q --no-build-isolation -C build-dir=$(VENV_ABS)/build/$(1) ./interfaces/$(1)); fi
	touch $$@
endef
$(eval $(call subset_package,tf2_msgs))
$(eval $(call subset_package,control_msgs))

# rci_driver itself, editable (code changes need no reinstall; entry points do). pip's editable
# install skips data_files, so add the ament index entries by hand, as links into the source tree:
# get_package_share_directory("rci_driver") then finds package.xml and config/.
$(VENV_ABS)/.stamp-package: $(VENV_ABS)/.stamp-requirements setup.py setup.cfg package.xml
	@$(call timed,rci_driver (editable),$(PIP) install -q --no-deps -e .)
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
