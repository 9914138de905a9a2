"""Imports run one way: every folder of jaxtrav imports only folders below it (the import graph, read from the
sources, function-level imports included)."""
import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "jaxtrav"

# Lowest first; units of one rank never import each other.
LAYERS = (
    ("config", "console", "deploy", "runs"),   # data, helpers, run-directory files; deploy.py: the numpy-only runtime
    ("jaxtrav",),                        # the package itself: gymnasium registration, configure_xla
    ("robot", "terrain"),
    ("physics", "sensing"),
    ("env",),
    ("eval",),                           # episodes, suites, metrics, the behaviour matrix, plots
    ("agents", "baseline"),              # the learned policy and the thesis's pipeline
    ("compare",),                        # every method side by side, the offline grader, the report
    ("distill",),
    ("studies", "bench"),
)
RANK = {unit: i for i, units in enumerate(LAYERS) for unit in units}


def unit_of(module: str) -> str:
    """jaxtrav.<folder or module>[.<...>] -> folder or module name; jaxtrav -> "jaxtrav"."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "jaxtrav"


def imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and node.module.split(".")[0] == "jaxtrav":
            if node.module == "jaxtrav":
                yield from (f"jaxtrav.{a.name}" if (PKG / a.name).exists() or (PKG / f"{a.name}.py").exists()
                            else "jaxtrav" for a in node.names)
            else:
                yield node.module
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.split(".")[0] == "jaxtrav")


def test_every_unit_has_a_layer():
    units = {p.name for p in PKG.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    units |= {p.stem for p in PKG.glob("*.py") if p.stem != "__init__"}
    assert units | {"jaxtrav"} == set(RANK), sorted(units ^ (set(RANK) - {"jaxtrav"}))


def test_imports_run_one_way():
    bad = []
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG.parent).with_suffix("")
        src = unit_of(".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts))
        for module in imports(path):
            dst = unit_of(module)
            if dst != src and RANK[dst] >= RANK[src]:
                bad.append(f"{path.relative_to(PKG.parent)}: {src} (layer {RANK[src]}) imports {module} "
                           f"(layer {RANK[dst]})")
    assert not bad, "\n".join(bad)
