// ramgen/panda.hpp: the C++ face of the generated panda controller (panda_ram, default law).
//
//   ramgen::panda::Controller  RAII owner of one controller (see ramgen/controller.hpp);
//                              create_default() takes the gains and initial estimates that
//                              panda_gains.h holds (those of scenarios/panda_weld.toml).
// Link ramgen::panda (CMake: find_package(ramgen_panda CONFIG REQUIRED)).
#ifndef RAMGEN_PANDA_HPP
#define RAMGEN_PANDA_HPP

#include "panda_gains.h" /* includes panda_ram.h */
#include "ramgen/controller.hpp"

RAMGEN_ROBOT(panda, panda_ram, PANDA_RAM);

#endif  // RAMGEN_PANDA_HPP
