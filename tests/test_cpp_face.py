"""examples/cpp: the CMake package of the generated controllers installs into a prefix,
find_package finds it from another project, the C++17 face builds with -Wall -Wextra
-Werror -pedantic, and the consumer's paper run commands examples/embed's torques bit for
bit; the face's errors come back as Status values."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from test_embed import EMBED, MAKE, ROOT, _run

CPP = ROOT / "examples" / "cpp"
CMAKE = shutil.which("cmake")
CXX = shutil.which("g++") or shutil.which("c++")
pytestmark = pytest.mark.skipif(CMAKE is None or CXX is None or MAKE is None,
                                reason="cmake, a C++ compiler (g++) or make not found: the C++ face is not checked")

# A second consumer: the face's error paths and its views, on one robot's package.
CHECK_CMAKE = """cmake_minimum_required(VERSION 3.14)
project(face_check CXX)
find_package(ramgen_{robot} CONFIG REQUIRED)
add_executable(face_check main.cpp)
target_link_libraries(face_check PRIVATE ramgen::{robot})
set_target_properties(face_check PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
target_compile_options(face_check PRIVATE -Wall -Wextra -Werror -pedantic)
"""
CHECK_MAIN = r"""#include <cmath>
#include <cstdio>
#include <vector>
#include "ramgen/{robot}.hpp"
using C = ramgen::{robot}::Controller;
int main() {{
  auto made = C::create_default();
  if (!made.ok() || made.error() != ramgen::Status::ok) return 2;
  C c = std::move(made).value();
  std::vector<double> q(C::joints, 0.1), qd(C::joints, 0.0), x(C::tasks, 0.2), zero(C::tasks, 0.0);
  std::vector<double> short_q(C::joints - 1, 0.0);
  auto bad = c.step(0.0, short_q, qd, x, x, zero, zero);
  if (bad.ok() || bad.error() != ramgen::Status::argument) return 3;
  x[0] = NAN;
  auto nan = c.step(0.0, q, qd, x, x, zero, zero);
  if (nan.ok() || nan.error() != ramgen::Status::nonfinite_input) return 4;
  x[0] = 0.2;
  auto ok = c.step(0.0, q, qd, x, x, zero, zero);
  if (!ok.ok() || ok.value().size() != C::joints || ok.value().data() != c.outputs().tau) return 5;
  C moved = std::move(c);  // move-only RAII: the state goes with it
  if (moved.state().started != 1.0) return 6;
  auto again = moved.step(1e-3, q, qd, x, x, zero, zero);
  if (!again.ok()) return 7;
  std::vector<double> short_theta(1, 0.0);
  auto refused = C::create(moved.gains(), short_theta, short_theta, {{}}, short_theta, short_theta, short_theta);
  if (refused.ok() || refused.error() != ramgen::Status::argument) return 8;
  std::printf("ok %zu %zu %s\n", C::joints, C::tasks, ramgen::to_string(nan.error()));
  return 0;
}}
"""


def _install(tmp: Path, *options: str) -> Path:
    """Configure, build and install examples/cpp into tmp/prefix; nothing written into the tree."""
    before = sorted(p.name for p in CPP.iterdir())
    build, prefix = tmp / "build", tmp / "prefix"
    _run([CMAKE, "-S", CPP, "-B", build, *options], timeout=120)
    _run([CMAKE, "--build", build, "--parallel", "2"], timeout=600)
    _run([CMAKE, "--install", build, "--prefix", prefix], timeout=120)
    assert sorted(p.name for p in CPP.iterdir()) == before
    return prefix


def _consumer(source: Path, build: Path, prefix: Path, exe: str) -> Path:
    _run([CMAKE, "-S", source, "-B", build, f"-DCMAKE_PREFIX_PATH={prefix}", f"-DCMAKE_CXX_COMPILER={CXX}"],
         timeout=120)
    _run([CMAKE, "--build", build], timeout=300)
    return build / exe


def _face_check(robot: str, prefix: Path, tmp: Path) -> list[str]:
    src = tmp / f"check-{robot}"
    src.mkdir()
    (src / "CMakeLists.txt").write_text(CHECK_CMAKE.format(robot=robot))
    (src / "main.cpp").write_text(CHECK_MAIN.format(robot=robot))
    exe = _consumer(src, tmp / f"check-{robot}-build", prefix, "face_check")
    return _run([exe], timeout=60).stdout.split()


@pytest.fixture(scope="module")
def paper_prefix(tmp_path_factory) -> Path:
    prefix = _install(tmp_path_factory.mktemp("cpp-pkg"), "-DRAMGEN_PANDA=OFF")
    assert (prefix / "lib" / "cmake" / "ramgen_paper_arm" / "ramgen_paper_armConfig.cmake").is_file()
    assert (prefix / "include" / "ramgen" / "paper_arm.hpp").is_file()
    assert not (prefix / "lib" / "cmake" / "ramgen_panda").exists()
    return prefix


def test_consumer_matches_embed_bit_for_bit(paper_prefix, tmp_path):
    exe = _consumer(CPP / "consumer", tmp_path / "consumer", paper_prefix, "paper_consumer")
    _run([exe, "--duration", "2", "--tau", tmp_path / "tau_cpp.txt"], timeout=60)
    _run([MAKE, "-C", EMBED, f"BUILD={tmp_path / 'embed'}"], timeout=300)
    _run([tmp_path / "embed" / "embed", "--duration", "2", "--tau", tmp_path / "tau_c.txt"], timeout=60)
    tau_cpp, tau_c = np.loadtxt(tmp_path / "tau_cpp.txt"), np.loadtxt(tmp_path / "tau_c.txt")
    assert tau_cpp.shape == tau_c.shape == (2000, 3)
    assert float(np.max(np.abs(tau_cpp - tau_c))) == 0.0


def test_face_statuses_and_views(paper_prefix, tmp_path):
    assert _face_check("paper_arm", paper_prefix, tmp_path) == ["ok", "3", "3", "nonfinite_input"]


@pytest.mark.slow
def test_panda_package(tmp_path):
    """ramgen_panda (at -O0, its C is large) installs and its face steps."""
    prefix = _install(tmp_path, "-DRAMGEN_PAPER_ARM=OFF", "-DCMAKE_BUILD_TYPE=Debug")
    assert _face_check("panda", prefix, tmp_path) == ["ok", "7", "6", "nonfinite_input"]
