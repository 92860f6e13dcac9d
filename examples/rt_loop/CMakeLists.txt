# POSIX real-time loop around the generated paper arm controller (examples/rt_loop).
#   cmake -S . -B build && cmake --build build && ./build/rt_loop
cmake_minimum_required(VERSION 3.10)
project(ramgen_rt_loop C)

set(GEN "${CMAKE_CURRENT_SOURCE_DIR}/../../generated/paper_arm" CACHE PATH "generated model folder")
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()
set(THREADS_PREFER_PTHREAD_FLAG ON)
find_package(Threads REQUIRED)

add_executable(rt_loop main.c
  "${GEN}/paper_arm_model.c" "${GEN}/paper_arm_ram.c" "${GEN}/paper_arm_plant.c")
target_include_directories(rt_loop PRIVATE "${GEN}")
set_target_properties(rt_loop PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
# -O2 last, so it also wins over the Release default -O3 (the Makefile's flags).
target_compile_options(rt_loop PRIVATE -Wall -Wextra -Werror -pedantic $<$<CONFIG:Release>:-O2>)
target_link_libraries(rt_loop PRIVATE Threads::Threads m)
