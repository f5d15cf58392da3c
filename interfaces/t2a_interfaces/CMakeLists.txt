cmake_minimum_required(VERSION 3.10)

project(t2a_interfaces)

find_package(ament_cmake REQUIRED)
find_package(action_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  action/Perform.action
  DEPENDENCIES action_msgs
)

# The ROS 2 wheels on PyPI export their Python targets with the include directories of the machine
# that built them (/opt/python/cp311-cp311/...). Point those at this interpreter's and numpy's.
# Harmless on a regular ROS install, where no target names such a directory.
get_directory_property(_imported IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(_dirs AND "${_dirs}" MATCHES "/opt/python/cp")
    list(FILTER _dirs EXCLUDE REGEX "^/opt/python/cp")
    list(APPEND _dirs ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_dirs}")
  endif()
endforeach()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
