# Included by the interface packages' CMakeLists (ros/imarker_msgs, ros/fallback/*) after
# rosidl_generate_interfaces.
#
# The ROS 2 pip wheels were built in a manylinux container, and their exported
# <pkg>__rosidl_generator_py targets name that container's Python and numpy include folders
# (/opt/python/cp311-cp311/...). Replace include folders that do not exist on this machine by
# this Python's; on a regular ROS 2 install every folder exists and nothing changes.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development NumPy)
get_property(_imarker_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_target IN LISTS _imarker_imported)
  get_target_property(_includes ${_target} INTERFACE_INCLUDE_DIRECTORIES)
  if(NOT _includes)
    continue()
  endif()
  set(_kept "")
  set(_missing FALSE)
  foreach(_dir IN LISTS _includes)
    if(IS_ABSOLUTE "${_dir}" AND NOT EXISTS "${_dir}")
      set(_missing TRUE)
    else()
      list(APPEND _kept "${_dir}")
    endif()
  endforeach()
  if(_missing)
    list(APPEND _kept ${Python3_INCLUDE_DIRS} ${Python3_NumPy_INCLUDE_DIRS})
    list(REMOVE_DUPLICATES _kept)
    set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_kept}")
  endif()
endforeach()
