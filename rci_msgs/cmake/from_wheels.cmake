# Shared by this repository's interface packages (rci_msgs, and interfaces/tf2_msgs and
# interfaces/control_msgs, which include it from here): how to build an ament_cmake interface
# package against the ros-jazzy-* wheels of the running Python environment, and only what rclpy
# needs when it is built by pip for such an environment. On a sourced ROS 2 install (colcon)
# these macros change nothing: the full default generator set is used.

# The wheels' prefix, found from Python, into AMENT_PREFIX_PATH (read by the typesupport discovery
# at configure time) and CMAKE_PREFIX_PATH. No-op when it is already there.
macro(rci_use_ros_wheels)
  find_package(Python3 REQUIRED COMPONENTS Interpreter)
  execute_process(
    COMMAND "${Python3_EXECUTABLE}" -c
      "import pathlib, rosidl_generator_py as m; print(pathlib.Path(m.__file__).resolve().parents[4])"
    OUTPUT_VARIABLE _ros_prefix
    OUTPUT_STRIP_TRAILING_WHITESPACE
    RESULT_VARIABLE _ros_prefix_result
    ERROR_QUIET)
  if(_ros_prefix_result EQUAL 0 AND EXISTS "${_ros_prefix}/share/ament_index")
    set(_ament_prefix_path "$ENV{AMENT_PREFIX_PATH}")
    string(REPLACE ":" ";" _ament_prefixes "${_ament_prefix_path}")
    if(NOT _ros_prefix IN_LIST _ament_prefixes)
      if(_ament_prefix_path STREQUAL "")
        set(ENV{AMENT_PREFIX_PATH} "${_ros_prefix}")
      else()
        set(ENV{AMENT_PREFIX_PATH} "${_ament_prefix_path}:${_ros_prefix}")
      endif()
    endif()
    list(APPEND CMAKE_PREFIX_PATH "${_ros_prefix}")
  endif()
endmacro()

# The rosidl generators: the default set. With RCI_PYTHON_ONLY (the pip builds for the wheels
# set it) the four C++ generators, half of the build, are unregistered again: rclpy loads only the
# C message code, its C type supports (introspection, Fast DDS) and the Python bindings.
option(RCI_PYTHON_ONLY "generate only what rclpy needs (C type supports, Python)" OFF)
macro(rci_find_generators)
  find_package(rosidl_default_generators REQUIRED)
  if(RCI_PYTHON_ONLY)
    list(FILTER AMENT_EXTENSIONS_rosidl_generate_idl_interfaces EXCLUDE REGEX
         "^rosidl_(generator_cpp|typesupport_cpp|typesupport_introspection_cpp|typesupport_fastrtps_cpp):")
    message(STATUS "RCI_PYTHON_ONLY: generators ${AMENT_EXTENSIONS_rosidl_generate_idl_interfaces}")
  endif()
endmacro()

# The wheels were built in a manylinux container: their exported *__rosidl_generator_py targets
# list include directories under /opt/python/... that do not exist here, and CMake refuses to
# generate with a missing imported include directory. Drop those entries (no-op elsewhere).
macro(rci_fix_wheel_include_dirs)
  get_property(_imported_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _imported_targets)
    get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_includes)
      list(FILTER _includes EXCLUDE REGEX "^/opt/python/")
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_includes}")
    endif()
  endforeach()
endmacro()
