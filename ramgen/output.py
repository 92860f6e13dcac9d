"""Results folders and files: the ``--out`` check and staged publishing (nothing half-written)."""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

from ramgen.errors import UsageError


def out_problem(out: Path) -> str | None:
    """Why ``out`` cannot become a folder of results, naming what was typed (None: it can):
    it, or a folder above it, is a file; the nearest existing folder above it is not
    writable."""
    out = Path(out)
    if out.exists():
        return None if out.is_dir() else f"{out} exists and is not a folder"
    for up in Path(os.path.abspath(out)).parents:
        if up.exists():
            if not up.is_dir():
                return f"{out}: {up} is a file, not a folder"
            if not os.access(up, os.W_OK | os.X_OK):
                return f"{out}: cannot create it in {up} (permission denied)"
            return None
    return None


def check_out(out: Path) -> Path:
    out = Path(out)
    problem = out_problem(out)
    if problem:
        raise UsageError(f"ramgen: --out: {problem}")
    return out


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def staged_output(out: Path):
    """A temporary folder beside ``out`` (same filesystem), published into ``out`` only
    when the block succeeds: a new ``out`` appears whole (one rename); into an existing
    one the files are moved one by one."""
    out = check_out(out)
    parent = out.resolve().parent
    made = []
    try:
        for d in reversed([parent, *parent.parents]):
            if not d.exists():
                d.mkdir()
                made.append(d)
        tmp = Path(tempfile.mkdtemp(prefix=".ramgen-", dir=parent))
    except OSError as exc:   # the staging folder's name is ours, not the user's: name --out
        if made:
            shutil.rmtree(made[0], ignore_errors=True)
        raise UsageError(f"ramgen: --out: {out}: cannot create it ({exc.strerror or exc})") from None
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; a result folder follows the umask
    try:
        yield tmp
        if not out.exists():
            os.replace(tmp, out)
        else:
            for p in sorted(tmp.iterdir()):
                os.replace(p, out / p.name)
    except BaseException:
        if made:  # the folders this run created hold nothing else
            shutil.rmtree(made[0], ignore_errors=True)
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def staged_file(path: Path):
    """A temporary name beside ``path`` (same folder, same suffix), renamed to ``path`` only
    when the block succeeds; removed otherwise."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}-", suffix=path.suffix, dir=path.resolve().parent)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
