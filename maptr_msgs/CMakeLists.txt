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

# The ROS 2 wheels on PyPI export targets whose include directories name the interpreter
# they were built with (/opt/python/...). On a real ROS install nothing matches and this
# block does nothing; with the wheels it points those entries at this interpreter's headers.
find_package(Python3 COMPONENTS Interpreter Development NumPy)
if(Python3_FOUND)
  get_property(_maptr_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_target IN LISTS _maptr_targets)
    get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(_dirs AND "${_dirs}" MATCHES "/opt/python/")
      set(_fixed "")
      foreach(_dir IN LISTS _dirs)
        if(_dir MATCHES "^/opt/python/")
          list(APPEND _fixed ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
        else()
          list(APPEND _fixed ${_dir})
        endif()
      endforeach()
      list(REMOVE_DUPLICATES _fixed)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
    endif()
  endforeach()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
