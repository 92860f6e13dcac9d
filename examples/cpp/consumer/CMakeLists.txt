# A consumer of the installed ramgen_paper_arm package: the paper scenario in C++17.
#   cmake -S . -B build -DCMAKE_PREFIX_PATH=P && cmake --build build && ./build/paper_consumer
# (P: the prefix `cmake --install` of ../ wrote to.)
cmake_minimum_required(VERSION 3.14)
project(ramgen_consumer CXX)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()
find_package(ramgen_paper_arm CONFIG REQUIRED)

add_executable(paper_consumer main.cpp)
target_link_libraries(paper_consumer PRIVATE ramgen::paper_arm ramgen::paper_arm_plant)
set_target_properties(paper_consumer PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
if(MSVC)
  target_compile_options(paper_consumer PRIVATE /W4 /WX)
else()
  target_compile_options(paper_consumer PRIVATE -Wall -Wextra -Werror -pedantic $<$<CONFIG:Release>:-O2>)
endif()
