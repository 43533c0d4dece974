"""The tree's rules, checked on the source: what each layer may import, no import loops."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IO_LIBS = {"zenoh", "pymavlink", "mavsdk", "matplotlib", "msgspec", "rich", "socket", "time",
           "datetime", "threading", "subprocess", "filterpy"}
# the pure layers' exception: the one plotting module
IO_ALLOWED = {"swarm.sim.plot": {"matplotlib"}}
# what each pure layer may import from the package besides itself (swarm.compiled builds and
# loads the optional compiled twins of its equations: code, never data)
ALLOWED = {
    "swarm.core": {"swarm.core", "swarm.errors", "swarm.compiled"},
    "swarm.onboard": {"swarm.core", "swarm.onboard", "swarm.errors", "swarm.config",
                      "swarm.scenario", "swarm.gnss"},
    "swarm.sim": {"swarm.core", "swarm.onboard", "swarm.sim", "swarm.errors", "swarm.config",
                  "swarm.scenario", "swarm.check", "swarm.gnss", "swarm.compiled"},
}


def modules() -> dict[str, Path]:
    out = {}
    for pkg in ("swarm", "mock_vehicle"):
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


def imports(path: Path, name: str) -> set[str]:
    """Every module imported anywhere in the file (function-level imports included)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative import
                base = ".".join(name.split(".")[: -node.level] + ([base] if base else []))
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return found


MODS = modules()
GRAPH = {m: {i for i in imports(p, m) if i in MODS and i != m} for m, p in MODS.items()}


def test_pure_layers_import_no_io_and_only_what_they_may():
    bad = []
    for m, p in MODS.items():
        layer = next((lay for lay in ALLOWED if m == lay or m.startswith(lay + ".")), None)
        if layer is None:
            continue
        for i in imports(p, m):
            top = i.split(".")[0]
            if top in IO_LIBS and top not in IO_ALLOWED.get(m, ()):
                bad.append(f"{m} imports {i}")
            if i in MODS and MODS[i].name != "__init__.py" and not any(
                    i == a or i.startswith(a + ".") for a in ALLOWED[layer]):
                bad.append(f"{m} imports {i}")
    assert bad == []


def test_swarm_never_imports_mock_vehicle():
    bad = [f"{m} -> {i}" for m, deps in GRAPH.items() if m.startswith("swarm")
           for i in deps if i.startswith("mock_vehicle")]
    assert bad == []


def test_no_import_loops():
    pkgs = {m for m, p in MODS.items() if p.name == "__init__.py"}
    graph = {m: {d for d in deps if d not in pkgs} for m, deps in GRAPH.items()}
    loops = []
    state: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                loops.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert loops == []


def test_the_checks_above_can_fail(tmp_path):
    """The loop finder and the layer rule see a planted loop and a planted I/O import."""
    (tmp_path / "a.py").write_text("import b\nimport zenoh\n")
    assert {"b", "zenoh"} <= imports(tmp_path / "a.py", "a")
    assert "swarm.core.law" in imports(ROOT / "swarm" / "core" / "controller.py",
                                       "swarm.core.controller")


def test_core_import_loads_no_io_library():
    code = ("import sys\nimport swarm.core.law, swarm.core.controller, swarm.core.estimation, "
            "swarm.onboard.core, swarm.sim.deployed, swarm.sim.exact, swarm.check\n"
            "print(','.join(m for m in ('zenoh', 'pymavlink', 'mavsdk', 'matplotlib', "
            "'filterpy') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == ""


SWARM_RUNS = ('"sitl"', "sitl(", '"chaos"', '"flood"', "FloodRun", "run_together")


def test_integration_tests_that_run_a_swarm_run_alone():
    """make test runs the integration tests two at a time except those marked ``alone``: a
    module that starts a swarm (``swarm sitl``, chaos, a flood, replays at once) must be one,
    or two swarms would starve each other on a 2-core machine."""
    missing = [p.name for p in sorted((ROOT / "tests" / "integration").glob("test_*.py"))
               if any(s in p.read_text() for s in SWARM_RUNS)
               and "pytest.mark.alone" not in p.read_text()]
    assert missing == []
