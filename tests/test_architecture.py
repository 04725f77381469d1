"""The import graph follows the data flow, and no private name crosses a module.

Arm -> kinematics -> dynamics -> control -> simulate -> measures -> analysis -> sweep/tune ->
experiments: a module may import only from its own layer or below. A new module
must be placed in ``LAYERS`` (that is the point: say where it sits).
"""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]

LAYERS = {
    "soro_spt.quadrature": 0, "soro_spt.lie": 0, "soro_spt.pointwise": 0,
    "soro_spt.precision": 0,
    "soro_spt.arm": 1, "soro_spt.partition": 1,
    "soro_spt.kinematics": 2,
    "soro_spt.dynamics": 3, "soro_spt.articulated": 3, "soro_spt.forward_inverse": 3.2,
    "soro_spt.terms": 3.5,
    "soro_spt.loads": 3.4,
    "soro_spt.oracles": 3.5, "soro_spt.statics": 3.5, "soro_spt.energies": 3.5,
    "soro_spt.actuation": 3.7,
    "soro_spt.control": 4,
    "soro_spt.simulate": 5,
    "soro_spt.measures": 6,
    "soro_spt.analysis": 6.5,
    "soro_spt.sweep": 7, "soro_spt.tune": 7,
    "soro_spt.plotting": 8,
    "soro_spt": 9,  # the package's __init__ re-exports everything
    "experiments": 10, "benchmarks": 10,
}


def _layer(module: str):
    parts = module.split(".")
    for k in range(len(parts), 0, -1):
        key = ".".join(parts[:k])
        if key in LAYERS and not (key == "soro_spt" and k < len(parts)):
            return key, LAYERS[key]
    return None, None


def _modules():
    for base in ("soro_spt", "experiments", "benchmarks"):
        for path in sorted((ROOT / base).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            is_pkg = parts[-1] == "__init__"
            if is_pkg:
                parts = parts[:-1]
            yield ".".join(parts), path, is_pkg


def _imports(module, path, is_pkg):
    tree = ast.parse(path.read_text())
    package = module if is_pkg else module.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                yield target, alias.name, node.lineno
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, node.lineno


ALL_MODULES = {m for m, _, _ in _modules()}


def test_no_module_imports_upward_and_no_private_names_cross_modules():
    upward, private, unplaced = [], [], []
    for module, path, is_pkg in _modules():
        key, layer = _layer(module)
        if layer is None:
            unplaced.append(module)
            continue
        for target, name, line in _imports(module, path, is_pkg):
            if not target.split(".")[0] in ("soro_spt", "experiments", "benchmarks"):
                continue
            if name == "__version__":  # package metadata, not code
                continue
            full = f"{target}.{name}" if name else target
            tkey, tlayer = _layer(full if _layer(full)[0] else target)
            if tkey is None:
                tkey, tlayer = _layer(target)
            if tlayer is not None and tlayer > layer and key != "soro_spt":
                upward.append(f"{path.relative_to(ROOT)}:{line} {module} imports {full}")
            if name and name.startswith("_") and name != "__version__":
                # A private module is shared inside its own package; the programs
                # (experiments/, benchmarks/) are one package for this rule.
                home = module.split(".")[0]
                programs = {"experiments", "benchmarks"}
                same = (target.split(".")[0] == home or
                        {home, target.split(".")[0]} <= programs)
                if not (same and f"{target}.{name}" in ALL_MODULES):
                    private.append(f"{path.relative_to(ROOT)}:{line} imports {target}.{name}")
    assert not unplaced, f"modules not placed in a layer: {unplaced}"
    assert not upward, "imports against the data flow:\n" + "\n".join(upward)
    assert not private, "private names imported across modules:\n" + "\n".join(private)


def test_every_project_import_names_an_existing_module():
    """Imports inside functions run only when the function does: a relative import that
    points nowhere (``from .kinematics import x`` in a subpackage) would fail only then."""
    missing = []
    for module, path, is_pkg in _modules():
        for target, _, line in _imports(module, path, is_pkg):
            if target.split(".")[0] in ("soro_spt", "experiments", "benchmarks") and \
                    target not in ALL_MODULES:
                missing.append(f"{path.relative_to(ROOT)}:{line} imports from {target}")
    assert not missing, "imports of modules that do not exist:\n" + "\n".join(missing)


def _module_aliases(module, path, is_pkg):
    """Names a file binds to project modules (``from soro_spt import plotting``,
    ``import soro_spt.tune as t``), with the module each stands for."""
    tree = ast.parse(path.read_text())
    package = module if is_pkg else module.rsplit(".", 1)[0]
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                target = ".".join(base[:len(base) - (node.level - 1)] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                if f"{target}.{alias.name}" in ALL_MODULES:
                    names[alias.asname or alias.name] = f"{target}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in ALL_MODULES and alias.asname:
                    names[alias.asname] = alias.name
    return tree, names


def test_no_private_attribute_of_another_module_is_used():
    """``plotting._plt()`` is the same coupling as ``from soro_spt.plotting import _plt``."""
    private = []
    for module, path, is_pkg in _modules():
        tree, names = _module_aliases(module, path, is_pkg)
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                    and node.value.id in names and node.attr.startswith("_")
                    and not node.attr.startswith("__")):
                private.append(f"{path.relative_to(ROOT)}:{node.lineno} uses "
                               f"{names[node.value.id]}.{node.attr}")
    assert not private, "private names of other modules used:\n" + "\n".join(private)


#: Known to be over the limit (none today; name a module here only with the reason).
#: One concept, longer than the rest: the continuum tendon rod (an independent
#: reference model, its shooting, Newton and sampling together).
OVER_LIMIT: set[str] = {"soro_spt/oracles/tendon_rod.py"}


def test_library_modules_stay_small():
    big = {str(p.relative_to(ROOT)): n for p in (ROOT / "soro_spt").rglob("*.py")
           if (n := len(p.read_text().splitlines())) > 310}
    assert not set(big) - OVER_LIMIT, f"modules over ~300 lines (split them by concept): {big}"
