"""One install per program (#20): the extras of pyproject.toml, the entry modules' checks
of them, and the imports of the code agree.

* each entry point exits 2 with a message naming the extra and the missing module when
  a module of its extra is hidden (``importlib.util.find_spec`` patched), and runs the
  program otherwise;
* each entry module's ``REQUIRES`` is exactly its extra in ``pyproject.toml`` (the base
  for ``nbv-rec``); ``all`` is both extras and ``dev`` has ``all``;
* every third-party module the code of a package imports (lazily inside functions too)
  is in its program's list: the daemon and recordings never need torch, numba or
  scikit-learn, the trainer never dynamixel-sdk or pyrealsense2;
* importing an entry module imports no third-party module (``--help`` stays instant).

``scripts/check_extras.sh`` (``make extras``) installs each extra in a fresh venv and
runs the programs there.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import re
import subprocess
import sys
import tomllib
from collections.abc import Callable, Iterator, Mapping
from importlib.machinery import ModuleSpec
from pathlib import Path

import pytest

import daemon.entry
import recordings.entry
import trainer.entry

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
OWN = {"daemon", "recordings", "trainer", "firmware_config"}
# Modules (a file, or a directory ending in /) that only tests and benchmarks import,
# with what they may need beyond the program's list (the dev extra has it): the Betti
# engine's reference (ripser.py) and the synthetic test data (trimesh meshes).
DEV_ONLY = {"trainer/topology/reference.py": {"ripser"},
            "trainer/testing/": {"trimesh", "ripser"}}


def _dev_only(rel: str) -> set[str]:
    return {m for key, mods in DEV_ONLY.items()
            if rel == key or (key.endswith("/") and rel.startswith(key)) for m in mods}


# --------------------------------------------------------------------------- helpers
def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirement(req: str) -> tuple[str, set[str]]:
    """``'dask[distributed]>=2024.1'`` -> ``('dask', {'distributed'})``."""
    m = re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)\s*(?:\[([^\]]*)\])?", req)
    assert m is not None, req
    extras = {e.strip() for e in (m.group(2) or "").split(",") if e.strip()}
    return _norm(m.group(1)), extras


def _names(reqs: list[str], *, expand: bool = True) -> set[str]:
    """Requirement names of a list, this project's own extras (``topo-nbv[x]``)
    expanded when ``expand``."""
    own = _norm(PYPROJECT["project"]["name"])
    out: set[str] = set()
    for req in reqs:
        name, extras = _requirement(req)
        if name == own and expand:
            for extra in extras:
                out |= _names(PYPROJECT["project"]["optional-dependencies"][extra])
        else:
            out.add(name)
    return out


def _extra(name: str) -> set[str]:
    return _names(PYPROJECT["project"]["optional-dependencies"][name])


def _keys(requires: Mapping[str, str]) -> set[str]:
    return {_norm(k) for k in requires}


def _hide(monkeypatch: pytest.MonkeyPatch, *modules: str) -> None:
    """``importlib.util.find_spec`` answers None for ``modules``, as if not installed."""
    real: Callable[..., ModuleSpec | None] = importlib.util.find_spec

    def find_spec(name: str, package: str | None = None) -> ModuleSpec | None:
        if name.split(".", maxsplit=1)[0] in modules:
            return None
        return real(name, package)

    monkeypatch.setattr(importlib.util, "find_spec", find_spec)


def _run(monkeypatch: pytest.MonkeyPatch, main: Callable[[], None], *argv: str) -> int:
    monkeypatch.setattr(sys, "argv", list(argv))
    with pytest.raises(SystemExit) as exc:
        main()
    code = exc.value.code
    return code if isinstance(code, int) else (0 if code is None else 1)


# --------------------------------------------------------------------------- the message
@pytest.mark.parametrize(("main", "program", "extra", "hidden", "named"), [
    (trainer.entry.main, "nbv-train", "trainer", ("torch", "numba"), ("torch", "numba")),
    (trainer.entry.main, "nbv-train", "trainer", ("sklearn",), ("scikit-learn (sklearn)",)),
    (daemon.entry.main, "nbv-capture", "daemon", ("dynamixel_sdk", "pyrealsense2"),
     ("dynamixel-sdk (dynamixel_sdk)", "pyrealsense2")),
    (daemon.entry.main, "nbv-capture", "daemon", ("open3d",), ("open3d",)),
])
def test_missing_module_names_the_extra(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], *,
        main: Callable[[], None], program: str, extra: str, hidden: tuple[str, ...],
        named: tuple[str, ...]) -> None:
    _hide(monkeypatch, *hidden)
    assert _run(monkeypatch, main, program, "--help") == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err == (f"{program} needs the '{extra}' extra: pip install 'topo-nbv[{extra}]' "
                   f"(missing: {', '.join(named)})\n")


def test_the_message_of_the_issue(monkeypatch: pytest.MonkeyPatch,
                                  capsys: pytest.CaptureFixture[str]) -> None:
    _hide(monkeypatch, "torch", "numba")
    assert _run(monkeypatch, trainer.entry.main, "nbv-train", "betti", "x.npy") == 2
    assert capsys.readouterr().err.strip() == (
        "nbv-train needs the 'trainer' extra: pip install 'topo-nbv[trainer]' "
        "(missing: torch, numba)")


@pytest.mark.parametrize(("main", "program"), [
    (daemon.entry.main, "nbv-capture"), (trainer.entry.main, "nbv-train"),
    (recordings.entry.main, "nbv-rec")])
def test_everything_installed_runs_the_program(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        main: Callable[[], None], program: str) -> None:
    assert _run(monkeypatch, main, program, "--help") == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"Usage: {program} [OPTIONS] COMMAND"), out
    assert "needs the" not in err


def test_the_other_programs_extra_is_not_needed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The daemon's entry does not look at the trainer's modules, nor the other way."""
    _hide(monkeypatch, "torch", "numba", "sklearn")
    assert _run(monkeypatch, daemon.entry.main, "nbv-capture", "--help") == 0
    monkeypatch.undo()
    _hide(monkeypatch, "dynamixel_sdk", "pyrealsense2", "serial")
    assert _run(monkeypatch, trainer.entry.main, "nbv-train", "--help") == 0


def test_nbv_rec_export_needs_open3d(monkeypatch: pytest.MonkeyPatch,
                                     capsys: pytest.CaptureFixture[str],
                                     tmp_path: Path) -> None:
    _hide(monkeypatch, "open3d")
    code = _run(monkeypatch, recordings.entry.main, "nbv-rec", "-vv", "export",
                str(tmp_path / "seg.mcap"), "--capture", "0", "-o", str(tmp_path / "v.ply"))
    assert code == 2
    assert capsys.readouterr().err == (
        "nbv-rec export needs the 'daemon' or 'trainer' extras: pip install "
        "'topo-nbv[daemon]' or 'topo-nbv[trainer]' (missing: open3d)\n")
    # its help, and the other commands, need only the base
    assert _run(monkeypatch, recordings.entry.main, "nbv-rec", "export", "--help") == 0
    assert _run(monkeypatch, recordings.entry.main, "nbv-rec", "ls", str(tmp_path)) in (0, 2)
    assert "needs the" not in capsys.readouterr().err


def test_nbv_rec_command_parsing() -> None:
    cmd = recordings.entry._command
    assert cmd(["export", "f"]) == "export"
    assert cmd(["-v", "--verbose", "export", "f"]) == "export"
    assert cmd(["export", "--help"]) is None
    assert cmd(["--help"]) is None
    assert cmd(["--version"]) is None
    assert cmd([]) is None


# --------------------------------------------------------------------------- pyproject
def test_scripts_point_at_the_entry_modules() -> None:
    assert PYPROJECT["project"]["scripts"] == {
        "nbv-capture": "daemon.entry:main",
        "nbv-rec": "recordings.entry:main",
        "nbv-train": "trainer.entry:main",
    }


def test_each_entry_checks_exactly_its_extra() -> None:
    assert _names(PYPROJECT["project"]["dependencies"]) == _keys(recordings.entry.REQUIRES)
    assert _extra("daemon") == _keys(daemon.entry.REQUIRES)
    assert _extra("trainer") == _keys(trainer.entry.REQUIRES)
    assert daemon.entry.EXTRA == "daemon"
    assert trainer.entry.EXTRA == "trainer"
    for command, requires in recordings.entry.COMMAND_REQUIRES.items():
        for extra in recordings.entry.COMMAND_EXTRAS:
            assert _keys(requires) <= _extra(extra), (command, extra)


def test_all_and_dev() -> None:
    assert _extra("all") == _extra("daemon") | _extra("trainer")
    assert _extra("dev") >= _extra("all")
    assert set(PYPROJECT["project"]["optional-dependencies"]) == {
        "daemon", "trainer", "all", "dev"}


def test_each_machine_gets_only_its_own() -> None:
    assert not _extra("daemon") & {"torch", "numba", "scikit-learn", "ripser"}
    assert not _extra("trainer") & {"dynamixel-sdk", "pyrealsense2", "pyserial"}
    base = _names(PYPROJECT["project"]["dependencies"])
    assert not base & (_extra("daemon") | _extra("trainer"))


def test_torch_admits_the_pinned_cpu_wheel() -> None:
    from packaging.requirements import Requirement

    (torch,) = [Requirement(r) for r in PYPROJECT["project"]["optional-dependencies"]["trainer"]
                if _requirement(r)[0] == "torch"]
    assert torch.specifier.contains("2.13.0")
    assert torch.specifier.contains("2.13.0+cpu")


def test_the_wheel_carries_the_data_files() -> None:
    setuptools = PYPROJECT["tool"]["setuptools"]
    data = setuptools["package-data"]
    assert setuptools["include-package-data"] is False  # package-data is the whole list
    assert "trainer.pretrained" in data and "*.npz" in data["trainer.pretrained"]
    sample = sorted((ROOT / "recordings").glob("samples/*/*/segment-*.mcap"))
    assert sample, "the sample recording is gone"
    globs = data["recordings"]
    for f in sample:
        rel = f.relative_to(ROOT / "recordings")
        assert any(rel.match(g) for g in globs), rel


# --------------------------------------------------------------------------- the code
def _third_party_imports(path: Path) -> Iterator[str]:
    """Top-level names of the modules ``path`` imports (anywhere: lazy imports inside
    functions, ``import_module``/``find_spec`` of a constant), stdlib and own left out."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and getattr(node.func, "attr", getattr(node.func, "id", None))
              in ("import_module", "find_spec", "__import__")):
            names = [node.args[0].value]
        for name in names:
            top = name.split(".")[0]
            if top not in sys.stdlib_module_names and top not in OWN and top != "__future__":
                yield top


@pytest.mark.parametrize(("package", "allowed"), [
    ("recordings", set(recordings.entry.REQUIRES.values())
     | {m for r in recordings.entry.COMMAND_REQUIRES.values() for m in r.values()}),
    ("daemon", set(recordings.entry.REQUIRES.values()) | set(daemon.entry.REQUIRES.values())),
    ("trainer", set(recordings.entry.REQUIRES.values()) | set(trainer.entry.REQUIRES.values())),
])
def test_the_code_imports_only_its_lists(package: str, allowed: set[str]) -> None:
    stray: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel.startswith("recordings/samples/"):  # the sample's maker: not in the wheel
            continue
        extra = allowed | _dev_only(rel)
        for top in _third_party_imports(path):
            if top not in extra:
                stray.setdefault(top, set()).add(rel)
    assert not stray, f"{package} imports modules outside its extra: {stray}"


def _own_imports(path: Path) -> Iterator[str]:
    """Dotted names of the project modules ``path`` imports (``from a.b import c`` gives
    ``a.b`` and ``a.b.c``)."""
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
            yield from (f"{node.module}.{a.name}" for a in node.names)


def test_the_dev_only_modules_stay_out_of_the_programs() -> None:
    for key in DEV_ONLY:
        module = key.removesuffix("/").removesuffix(".py").replace("/", ".")
        users = [rel for path in sorted((ROOT / key.split("/")[0]).rglob("*.py"))
                 if not _dev_only(rel := path.relative_to(ROOT).as_posix())
                 and any(name == module or name.startswith(module + ".")
                         for name in _own_imports(path))]
        assert users == [], f"{module} (dev only) is imported by {users}"


def test_the_entry_modules_import_nothing_heavy() -> None:
    code = ("import json, sys, daemon.entry, recordings.entry, trainer.entry\n"
            "own = {'daemon', 'recordings', 'trainer', 'firmware_config'}\n"
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules}"
            " - set(sys.stdlib_module_names) - own)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT).stdout
    # site hooks of the venv (editable finders, distutils shims) are not the code's
    imported = [m for m in json.loads(out) if not m.startswith("_") and m != "sitecustomize"]
    assert imported == [], imported
