# Reference integration of the generated RAM controller (paper_arm, paper scenario).
#   cmake -S . -B build && cmake --build build && ./build/embed
cmake_minimum_required(VERSION 3.10)
project(ramgen_embed C)

set(GEN "${CMAKE_CURRENT_SOURCE_DIR}/../../generated/paper_arm" CACHE PATH "generated model folder")
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()

add_executable(embed main.c
  "${GEN}/paper_arm_model.c" "${GEN}/paper_arm_ram.c" "${GEN}/paper_arm_plant.c")
target_include_directories(embed PRIVATE "${GEN}")
set_target_properties(embed PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF)
if(MSVC)
  target_compile_options(embed PRIVATE /W4 /WX)
else()
  # -O2 last, so it also wins over the Release default -O3 (the Makefile's flags).
  target_compile_options(embed PRIVATE -Wall -Wextra -Werror -pedantic $<$<CONFIG:Release>:-O2>)
  target_link_libraries(embed PRIVATE m)
endif()
