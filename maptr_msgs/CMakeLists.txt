cmake_minimum_required(VERSION 3.16)
project(maptr_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MapElement.msg"
  "msg/MapElementArray.msg"
  DEPENDENCIES std_msgs geometry_msgs
)

include(${CMAKE_CURRENT_LIST_DIR}/cmake/fix_wheel_include_dirs.cmake)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
