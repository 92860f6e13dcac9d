"""The documentation holds: the README stays short, every relative link of README.md and
docs/*.md names a file that exists (and an ``#anchor`` a heading of it), and the README's shell
commands are the ones the doc-test runs, literally and in order, in a clone of the repository
(``make test-slow``)."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
MAX_README_LINES = 300

# Every command of the README's shell blocks (```sh, ```bash, ```shell, ```console), in order.
# test_readme_commands_run_in_a_clone runs each of them; a command added to the README and not
# here fails test_readme_commands_are_the_doc_tests.
README_COMMANDS = [
    "make simulate",
    "make test",
    ".venv/bin/ramgen generate myarm.toml --out mygen",
    ".venv/bin/ramgen scenario new myarm --generated mygen --out myarm_circle.toml",
    ".venv/bin/ramgen check-gains --scenario myarm_circle.toml --generated mygen",
    ".venv/bin/ramgen simulate --scenario myarm_circle.toml --generated mygen --out myrun",
    ".venv/bin/ramgen simulate --scenario myarm_circle.toml --generated mygen --plant mujoco --out myrun_mj",
]
# `make test` inside the doc-test would run the doc-test again: it runs the fast tier instead.
NO_RECURSION = {"make test": "PYTEST_ARGS=\"-m 'fast and not slow' -x -q\""}
SHELL = ("sh", "bash", "shell", "console")
FENCE = re.compile(r"^```(\w*)[^\n]*\n(.*?)^```", re.M | re.S)
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def doc_files() -> list[Path]:
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def fenced(text: str) -> list[tuple[str, str]]:
    """(language, body) of every fenced block."""
    return [(m.group(1).lower(), m.group(2)) for m in FENCE.finditer(text)]


def without_code(text: str) -> str:
    """The text with fenced blocks and inline code removed (links there are not links)."""
    text = FENCE.sub("", text)
    return re.sub(r"`[^`\n]*`", "", text)


def shell_commands(text: str) -> list[str]:
    """The commands of the shell blocks: comments dropped, a console block's `$ ` lines only."""
    out = []
    for lang, body in fenced(text):
        if lang not in SHELL:
            continue
        for line in body.splitlines():
            if lang == "console":
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            line = re.sub(r"(^|\s+)#.*$", "", line).strip()
            if line:
                out.append(line)
    return out


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, code marks and punctuation dropped, spaces to '-'."""
    h = re.sub(r"[`*_]{1,2}(?=\S)|(?<=\S)[`*_]{1,2}", "", heading.strip()).lower()
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """Every heading's anchor in a Markdown file (repeated headings get -1, -2, ...)."""
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", path.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        s = slug(m.group(1))
        n = seen.get(s, 0)
        seen[s] = n + 1
        out.add(s if n == 0 else f"{s}-{n}")
    return out


def test_readme_is_short():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_README_LINES, f"README.md has {n} lines (at most {MAX_README_LINES}: move the rest into docs/)"


def test_slug_follows_github():
    assert slug("The paper's result") == "the-papers-result"
    assert slug("`ramgen sweep`") == "ramgen-sweep"
    assert slug("The welding seam: the Panda, three levels, an unknown torch") == \
        "the-welding-seam-the-panda-three-levels-an-unknown-torch"
    assert slug("Structured steps: tried and dropped") == "structured-steps-tried-and-dropped"


@pytest.mark.parametrize("doc", doc_files(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_relative_links_resolve(doc):
    bad = []
    for target in LINK.findall(without_code(doc.read_text(encoding="utf-8"))):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target):   # http:, https:, mailto:
            continue
        file, _, anchor = target.partition("#")
        dest = (doc.parent / file).resolve() if file else doc
        if not dest.exists():
            bad.append(f"{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {dest.relative_to(ROOT)}")
    assert not bad, f"{doc.relative_to(ROOT)}: " + "; ".join(bad)


def test_readme_commands_are_the_doc_tests():
    """A shell command added to (or changed in) the README and not run by the doc-test fails here."""
    assert shell_commands(README.read_text(encoding="utf-8")) == README_COMMANDS


def test_shell_commands_reader():
    text = "```sh\nmake x   # a comment\n# only a comment\n\n./y --z\n```\n```console\n$ ramgen a\noutput\n```\n```toml\nk = 1\n```\n"
    assert shell_commands(text) == ["make x", "./y --z", "ramgen a"]


def readme_robot_file() -> str:
    """The robot file `myarm.toml` the README shows below its five commands."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Your own arm in five minutes", 1)[1].split("\n## ", 1)[0]
    toml = [body for lang, body in fenced(section) if lang == "toml"]
    assert toml, "README: no ```toml block (myarm.toml) under 'Your own arm in five minutes'"
    return toml[0]


def test_readme_robot_file_loads(tmp_path):
    from ramgen.describe.load import load_robot
    (tmp_path / "myarm.toml").write_text(readme_robot_file())
    robot = load_robot(tmp_path / "myarm.toml")
    assert robot.name == "myarm"


def _reuse_venv(clone: Path, env: dict) -> str | None:
    """Run the README's commands with this interpreter's venv instead of installing a new one,
    when it is one that `make venv` made (it has the `.installed` stamp): the clone's `.venv` is
    a link to it, the clone's pyproject.toml is dated before the stamp (so make does not install
    into it), and PYTHONPATH puts the clone's code first (ramgen from the clone, ramgen.derive
    from the clone's derive/ through a small import hook). Returns why not, or None."""
    venv = Path(os.environ.get("RAMGEN_DOCTEST_VENV", sys.prefix))
    stamp = venv / ".installed"
    if not stamp.exists():
        return f"{venv} has no .installed stamp"
    (clone / ".venv").symlink_to(venv, target_is_directory=True)
    t = stamp.stat().st_mtime - 60
    os.utime(clone / "pyproject.toml", (t, t))
    hook = clone.parent / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(
        "import importlib.machinery, sys\n"
        f"_DERIVE = {str(clone / 'derive')!r}\n"
        "class _Derive:\n"
        "    @classmethod\n"
        "    def find_spec(cls, name, path=None, target=None):\n"
        "        if name == 'ramgen.derive':\n"
        "            return importlib.util.spec_from_file_location(name, _DERIVE + '/__init__.py',\n"
        "                                                          submodule_search_locations=[_DERIVE])\n"
        "        return None\n"
        "import importlib.util\n"
        "sys.meta_path.insert(0, _Derive)\n")
    env["PYTHONPATH"] = os.pathsep.join([str(hook), str(clone)])
    return None


@pytest.mark.slow
def test_readme_commands_run_in_a_clone(tmp_path):
    """The README's commands, literally and in order, in a fresh clone of HEAD: `make simulate`,
    `make test` (the fast tier: the whole suite would run this test again), and the five
    commands of "Your own arm" with the README's myarm.toml."""
    clone = tmp_path / "ramgen"
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    subprocess.run(["git", "clone", "-q", "--no-checkout", str(ROOT), str(clone)], check=True)
    subprocess.run(["git", "-C", str(clone), "checkout", "-q", head], check=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "RAMGEN_GENERATED"))}
    env.pop("PYTHONPATH", None)
    why = _reuse_venv(clone, env)
    if why:
        print(f"doc-test: a fresh venv ({why})")
    (clone / "myarm.toml").write_text(readme_robot_file())
    for cmd in shell_commands(README.read_text(encoding="utf-8")):
        line = f"{cmd} {NO_RECURSION[cmd]}" if cmd in NO_RECURSION else cmd
        p = subprocess.run(["bash", "-c", line], cwd=clone, env=env, capture_output=True, text=True, timeout=1800)
        assert p.returncode == 0, f"README command `{line}` failed ({p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    for out in ("results/metrics.json", "results/fig5_tracking.png", "mygen/myarm/manifest.json", "myarm_circle.toml",
                "myrun/metrics.json", "myrun_mj/metrics.json"):
        assert (clone / out).exists(), out
