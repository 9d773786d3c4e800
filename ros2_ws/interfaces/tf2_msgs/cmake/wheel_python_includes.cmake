# The ros-jazzy-* PyPI wheels export their *__rosidl_generator_py targets with the
# wheel builder's include folders (/opt/python/cp311-cp311/include/python3.11 and
# its numpy), which do not exist here, and CMake refuses an imported target whose
# INTERFACE_INCLUDE_DIRECTORIES name a missing path. Point such entries at this
# interpreter's Python and numpy headers. Entries that exist are left alone, so on
# a full ROS install this does nothing. Needs CMake 3.21 (IMPORTED_TARGETS).

find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

get_property(_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imported)
  get_target_property(_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _dirs)
    continue()
  endif()
  set(_fixed "")
  foreach(_dir IN LISTS _dirs)
    if(EXISTS "${_dir}" OR _dir MATCHES "^\\$<")  # present, or a generator expression
      list(APPEND _fixed "${_dir}")
    elseif(_dir MATCHES "numpy")
      list(APPEND _fixed ${Python3_NumPy_INCLUDE_DIRS})
    elseif(_dir MATCHES "include/python3")
      list(APPEND _fixed ${Python3_INCLUDE_DIRS})
    else()
      list(APPEND _fixed "${_dir}")  # something else missing: let CMake report it
    endif()
  endforeach()
  list(REMOVE_DUPLICATES _fixed)
  if(NOT _fixed STREQUAL _dirs)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed}")
  endif()
endforeach()
