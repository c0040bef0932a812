"""The layers' one-way dependencies (docs/architecture.md), read from every module's imports with
ast, function-local imports included:

- formation/ (the mathematics) imports nothing from the rest of swarmctl;
- only swarmctl/bus/ imports zenoh (the tests too go through the bus port);
- only swarmctl/link/ and sim/ import pymavlink;
- sim/ imports nothing from swarmctl but the stdlib-only schema helper swarmctl.schema;
- an agent process (and the control law it runs) imports no numpy: it starts once per agent.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in the file, at any depth."""
    package = _module_name(path) if path.name == "__init__.py" else \
        _module_name(path).rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the importing package
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                name = ".".join([*base, node.module] if node.module else base)
            else:
                name = node.module or ""
            out.append((node.lineno, name))
            # `from pkg import mod` imports the module pkg.mod when there is one in the tree
            out += [(node.lineno, f"{name}.{alias.name}") for alias in node.names
                    if _is_module(f"{name}.{alias.name}")]
    return out


def _is_module(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def _files(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py") if ".venv" not in p.parts)


def _within(name: str, package: str) -> bool:
    return name == package or name.startswith(package + ".")


def _violations(files: list[Path], bad, allowed_in=()) -> list[str]:
    out = []
    for path in files:
        rel = path.relative_to(ROOT)
        if any(_within(_module_name(path), a) for a in allowed_in):
            continue
        out += [f"{rel}:{line}: imports {name}" for line, name in imports(path) if bad(name)]
    return sorted(set(out))


def test_the_import_reader_sees_function_local_and_relative_imports(tmp_path, monkeypatch):
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    mod = pkg / "mod.py"
    (pkg / "sibling.py").write_text("")
    mod.write_text("import os\n\ndef f():\n    from . import sibling, name\n    import zenoh.ext\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert imports(mod) == [(1, "os"), (4, "pkg"), (4, "pkg.sibling"), (5, "zenoh.ext")]


def test_formation_imports_nothing_from_the_rest_of_swarmctl():
    bad = _violations(_files("swarmctl/formation"),
                      lambda n: _within(n, "swarmctl") and not _within(n, "swarmctl.formation"))
    assert not bad, "the mathematics must not import upwards:\n" + "\n".join(bad)


def test_only_the_bus_imports_zenoh():
    # the bus layer's own tests may drive Zenoh directly: they prove that the configs the port
    # generates (access control, TLS) do what Zenoh is asked to do
    bad = _violations(_files("swarmctl", "sim", "tests"), lambda n: _within(n, "zenoh"),
                      allowed_in=("swarmctl.bus", "tests.unit.bus"))
    assert not bad, "zenoh outside swarmctl/bus/ (use swarmctl.bus.session):\n" + "\n".join(bad)


def test_only_the_link_and_the_emulator_import_pymavlink():
    bad = _violations(_files("swarmctl"), lambda n: _within(n, "pymavlink"),
                      allowed_in=("swarmctl.link",))
    assert not bad, "pymavlink outside swarmctl/link/ and sim/:\n" + "\n".join(bad)


def test_the_emulator_imports_nothing_from_swarmctl_but_the_schema_helper():
    bad = _violations(_files("sim"), lambda n: _within(n, "swarmctl") and n not in (
        "swarmctl", "swarmctl.schema") and not _within(n, "swarmctl.schema"))
    assert not bad, "sim/ must stand alone (swarmctl.schema only):\n" + "\n".join(bad)


@pytest.mark.parametrize("module", ["swarmctl.agent.runtime", "swarmctl.control",
                                    "swarmctl.formation.row"])
def test_an_agent_process_imports_no_numpy(module):
    code = (f"import sys, {module}; heavy = [m for m in ('numpy', 'scipy') "
            "if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"importing {module} loads {out.stdout.strip()}"
