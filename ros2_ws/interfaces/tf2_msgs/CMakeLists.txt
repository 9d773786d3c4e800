# geometry2's tf2_msgs, TFMessage only (see package.xml), for the PyPI ROS 2 Jazzy wheels:
# scripts/build_interfaces.py configures, builds and installs it into the venv.
cmake_minimum_required(VERSION 3.21)  # cmake/wheel_python_includes.cmake reads IMPORTED_TARGETS
project(tf2_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
  set(CMAKE_CXX_STANDARD_REQUIRED ON)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)
# After the generators, when every dependency's exported targets are imported.
include(cmake/wheel_python_includes.cmake)

ament_package()
