"""The import graph of the project: layers without cycles (AST over the source, no imports run).

Layers, lowest first: ``checks`` < ``games`` < ``racing`` < ``envs`` < ``agents`` < ``study``
< ``commands`` / ``cli``. A module may import its own layer and lower ones only; the project's
modules import each other in no circle; ``import agents`` does not load the study layer.
"""
import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAYERS = {"gne_racing_env": 0, "gne_racing_env.checks": 0, "gne_racing_env.games": 1, "gne_racing_env.racing": 2,
          "gne_racing_env.envs": 3, "agents": 4, "gne_racing_env.study": 5, "gne_racing_env.commands": 6,
          "gne_racing_env.cli": 6}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_modules() -> dict[str, Path]:
    files = [*ROOT.joinpath("gne_racing_env").rglob("*.py"), *ROOT.joinpath("agents").rglob("*.py")]
    return {module_name(p): p for p in files}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules that ``name`` imports anywhere in its file (functions included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{alias.name}" for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def layer(name: str) -> int:
    while name not in LAYERS:
        name = name.rpartition(".")[0]
    return LAYERS[name]


def graph() -> dict[str, set[str]]:
    modules = project_modules()
    return {name: imports_of(name, path, set(modules)) for name, path in modules.items()}


def test_the_parser_sees_relative_and_absolute_imports():
    g = graph()
    assert "gne_racing_env.racing.track" in g["gne_racing_env.racing.game"]       # from .track import
    assert "gne_racing_env.games.gnep" in g["gne_racing_env.racing.game"]         # from ..games.gnep import
    assert "gne_racing_env.racing.game" in g["agents.base"]                       # absolute import
    assert "agents.gne_mpc" in g["agents.opponents"]


def test_no_module_imports_a_higher_layer():
    upward = sorted((a, b) for a, targets in graph().items() for b in targets if layer(b) > layer(a))
    assert upward == []


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(g[node]):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for node in sorted(g):
        if node not in state:
            visit(node, [node])
    assert cycles == []


def test_import_agents_does_not_load_the_study_layer_or_the_env():
    code = ("import sys, agents; bad = sorted(m for m in sys.modules if m.startswith(('gne_racing_env.study', "
            "'gne_racing_env.envs', 'gne_racing_env.commands', 'pettingzoo'))); print(bad); sys.exit(bool(bad))")
    run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
