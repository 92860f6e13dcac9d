# The generated controllers as installable CMake packages, one per robot:
#   ramgen_paper_arm: ramgen::paper_arm (paper_arm_ram.c + paper_arm_model.c), ramgen::paper_arm_plant
#   ramgen_panda:     ramgen::panda, ramgen::panda_plant   (RAMGEN_PANDA=ON; its C takes 1-2 min at -O2)
# with the generated headers under <prefix>/include/ramgen/<robot>/ and the header-only C++17
# face (ramgen/controller.hpp, ramgen/<robot>.hpp) under <prefix>/include/.
#
#   cmake -S . -B build && cmake --build build && cmake --install build --prefix P
# then, in a consumer: find_package(ramgen_paper_arm CONFIG REQUIRED) with -DCMAKE_PREFIX_PATH=P.
cmake_minimum_required(VERSION 3.14)
project(ramgen_controllers VERSION 0.1.0 LANGUAGES C)

include(GNUInstallDirs)
include(CMakePackageConfigHelpers)

set(RAMGEN_GENERATED "${CMAKE_CURRENT_SOURCE_DIR}/../../generated" CACHE PATH "ramgen's generated/ folder")
option(RAMGEN_PAPER_ARM "build and install ramgen_paper_arm" ON)
option(RAMGEN_PANDA "build and install ramgen_panda" ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()

function(ramgen_robot ROBOT)
  set(gen "${RAMGEN_GENERATED}/${ROBOT}")
  set(hdr_dir "${CMAKE_INSTALL_INCLUDEDIR}/ramgen/${ROBOT}")
  set(cmake_dir "${CMAKE_INSTALL_LIBDIR}/cmake/ramgen_${ROBOT}")
  add_library(${ROBOT} "${gen}/${ROBOT}_ram.c" "${gen}/${ROBOT}_model.c")
  add_library(${ROBOT}_plant "${gen}/${ROBOT}_plant.c")
  foreach(lib ${ROBOT} ${ROBOT}_plant)
    add_library(ramgen::${lib} ALIAS ${lib})
    set_target_properties(${lib} PROPERTIES C_STANDARD 99 C_STANDARD_REQUIRED ON C_EXTENSIONS OFF
                                            OUTPUT_NAME ramgen_${lib} POSITION_INDEPENDENT_CODE ON)
    target_include_directories(${lib} PUBLIC
      "$<BUILD_INTERFACE:${gen}>" "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>"
      "$<INSTALL_INTERFACE:${hdr_dir}>" "$<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>")
    if(MSVC)
      target_compile_options(${lib} PRIVATE /W4 /WX)
    else()
      # -O2 last, so it also wins over the Release default -O3 (the flags of examples/embed).
      target_compile_options(${lib} PRIVATE -Wall -Wextra -Werror -pedantic $<$<CONFIG:Release>:-O2>)
      target_link_libraries(${lib} PUBLIC m)
    endif()
  endforeach()

  install(TARGETS ${ROBOT} ${ROBOT}_plant EXPORT ramgen_${ROBOT}Targets
          ARCHIVE DESTINATION "${CMAKE_INSTALL_LIBDIR}" LIBRARY DESTINATION "${CMAKE_INSTALL_LIBDIR}"
          RUNTIME DESTINATION "${CMAKE_INSTALL_BINDIR}")
  install(FILES "${gen}/${ROBOT}_ram.h" "${gen}/${ROBOT}_model.h" "${gen}/${ROBOT}_plant.h" "${gen}/${ROBOT}_gains.h"
          DESTINATION "${hdr_dir}")
  install(FILES include/ramgen/controller.hpp include/ramgen/${ROBOT}.hpp
          DESTINATION "${CMAKE_INSTALL_INCLUDEDIR}/ramgen")
  install(EXPORT ramgen_${ROBOT}Targets NAMESPACE ramgen:: DESTINATION "${cmake_dir}")
  configure_package_config_file(cmake/ramgenConfig.cmake.in
    "${CMAKE_CURRENT_BINARY_DIR}/ramgen_${ROBOT}Config.cmake" INSTALL_DESTINATION "${cmake_dir}")
  write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/ramgen_${ROBOT}ConfigVersion.cmake"
    COMPATIBILITY SameMajorVersion)
  install(FILES "${CMAKE_CURRENT_BINARY_DIR}/ramgen_${ROBOT}Config.cmake"
                "${CMAKE_CURRENT_BINARY_DIR}/ramgen_${ROBOT}ConfigVersion.cmake" DESTINATION "${cmake_dir}")
endfunction()

if(RAMGEN_PAPER_ARM)
  ramgen_robot(paper_arm)
endif()
if(RAMGEN_PANDA)
  ramgen_robot(panda)
endif()
