# The part of control_msgs 5.8.0 (ros-controls/control_msgs, BSD-3-Clause, see LICENSE) that
# control_msgs/action/FollowJointTrajectory needs. The three interface files are upstream's, unchanged,
# so the types hash as upstream's do (see README.md). In a workspace that has the real control_msgs,
# build that one instead of this.
cmake_minimum_required(VERSION 3.10)

project(control_msgs)

find_package(action_msgs REQUIRED)
find_package(ament_cmake REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  action/FollowJointTrajectory.action
  msg/JointComponentTolerance.msg
  msg/JointTolerance.msg
  DEPENDENCIES
    action_msgs
    builtin_interfaces
    geometry_msgs
    std_msgs
    trajectory_msgs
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
