// ramgen/paper_arm.hpp: the C++ face of the generated paper_arm controller (paper_arm_ram, default law).
//
//   ramgen::paper_arm::Controller  RAII owner of one controller (see ramgen/controller.hpp);
//                              create_default() takes the gains and initial estimates that
//                              paper_arm_gains.h holds (those of scenarios/paper.toml).
// Link ramgen::paper_arm (CMake: find_package(ramgen_paper_arm CONFIG REQUIRED)).
#ifndef RAMGEN_PAPER_ARM_HPP
#define RAMGEN_PAPER_ARM_HPP

#include "paper_arm_gains.h" /* includes paper_arm_ram.h */
#include "ramgen/controller.hpp"

RAMGEN_ROBOT(paper_arm, paper_arm_ram, PAPER_ARM_RAM);

#endif  // RAMGEN_PAPER_ARM_HPP
