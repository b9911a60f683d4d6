"""The layering of docs/architecture.md holds: the package's module-level imports form no cycle, and the
kernel layers never import the layers above them."""

import ast
from pathlib import Path

import torchdyn_arm

PACKAGE = Path(torchdyn_arm.__file__).parent

# docs/architecture.md, bottom up; a module may import its own layer's modules and those below
LAYERS = [
    {"_batch", "aot", "workers", "algebra"},
    {"structure", "solver", "attitude", "joints", "quaternion", "wrench"},
    {"algorithms.model"},
    {"algorithms.kinematics"},
    {"algorithms.lagrangian", "algorithms.crba"},
    {"algorithms.rnea"},
    {"residual"},
    {"fused", "fused_rigid", "fused_floating"},
    {"kernels"},
    {"fused_core"},
    {"calls"},
]


def test_the_chains_run_their_calls_on_the_kernels_only():
    """One formulation of a chain's dynamics in the library: the chains' modules hold no second one (the
    Jacobian form lives in tests/oracles.py), and their calls go through the one calls.run of serial.py."""
    for module in ("chain", "serial", "planar", "spatial"):
        src = (PACKAGE / f"{module}.py").read_text()
        for name in ("Kdot", "_bias", "_gyro", "_external", "_mass_from_jacobian"):
            assert name not in src, f"{module}.py computes dynamics itself ({name})"
        assert src.count("calls.run(") == (module == "serial"), module


def test_each_algorithm_is_defined_once():
    """The recursions live in torchdyn_arm/algorithms, one module each; no other module defines them."""
    names = {"kinematics": "kinematics", "dynamics_terms": "lagrangian", "mass_matrix": "crba",
             "inverse_dynamics": "rnea", "forward_dynamics": "rnea", "chain_params": "model", "unpack": "model"}
    for p in [*PACKAGE.glob("*.py"), *(PACKAGE / "algorithms").glob("*.py")]:
        tree = ast.parse(p.read_text())
        defined = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        for name, home in names.items():
            if name in defined:
                assert p == PACKAGE / "algorithms" / f"{home}.py", f"{name} is defined in {p.name}, not {home}.py"


def test_the_del_residual_is_assembled_once():
    """One DEL residual: the kernels of every system and the general tensor path run the midpoint rules of
    residual.py; no other module applies the attitude's midpoint rule or assembles a residual of its own."""
    for p in PACKAGE.glob("*.py"):
        src = p.read_text()
        if p.stem not in ("residual", "attitude"):
            assert "attitude.pullback(" not in src and "attitude.midpoint(" not in src, p.name
        defined = {n.name for n in ast.parse(src).body if isinstance(n, ast.FunctionDef)}
        if p.stem not in ("residual", "discrete"):  # discrete.del_residual: the same on a system's tensors
            assert "del_residual" not in defined, p.name
    for kernels in ("fused", "fused_rigid", "fused_floating"):
        assert "del_residual(" in (PACKAGE / f"{kernels}.py").read_text(), kernels


def module_imports(path: Path, package: str = "", nested: bool = False) -> set[str]:
    """The package modules ``path`` imports at module level (``from . import x``, ``from .x import y``,
    ``from ..x import y`` in a subpackage), named relative to ``torchdyn_arm`` (``algorithms.crba``); with
    ``nested`` also those imported inside functions (but a module ``__getattr__``'s: the forwarders of
    deprecated names to their new homes)."""
    out = set()
    tree = ast.parse(path.read_text())
    body = [n for n in tree.body if not (isinstance(n, ast.FunctionDef) and n.name == "__getattr__")]
    for node in (x for n in body for x in ast.walk(n)) if nested else tree.body:
        if not isinstance(node, ast.ImportFrom) or node.level == 0:
            continue
        prefix = (package + ".") if node.level == 1 and package else ""
        if node.module:
            parts = node.module.split(".")
            out.add(prefix + ".".join(parts[:2]) if parts[0] == "algorithms" else prefix + parts[0])
        else:
            out.update(prefix + a.name for a in node.names)
    return out


def graph(nested: bool = False) -> dict[str, set[str]]:
    mods = {p.stem: (p, "") for p in PACKAGE.glob("*.py") if p.stem != "__init__"}
    mods |= {f"algorithms.{p.stem}": (p, "algorithms") for p in (PACKAGE / "algorithms").glob("*.py")
             if p.stem != "__init__"}
    return {m: module_imports(p, pkg, nested) & set(mods) for m, (p, pkg) in mods.items()}


def test_module_imports_have_no_cycle():
    g = graph()
    state: dict[str, int] = {}

    def visit(m, path):
        if state.get(m) == 1:
            raise AssertionError(f"import cycle: {' -> '.join(path + [m])}")
        if state.get(m) == 2:
            return
        state[m] = 1
        for n in sorted(g[m]):
            visit(n, path + [m])
        state[m] = 2

    for m in sorted(g):
        visit(m, [])


def test_kernel_layers_import_only_downwards():
    """Also inside functions: a call-time import from a higher layer is the same dependency, hidden."""
    g = graph(nested=True)
    level = {m: i for i, layer in enumerate(LAYERS) for m in layer}
    for m, i in level.items():
        assert m in g, f"{m}.py is named in the layering but does not exist"
        up = sorted(n for n in g[m] if level.get(n, len(LAYERS)) > i)
        assert not up, f"{m} (layer {i}) imports {up} from the layers above it"


def test_package_digest_follows_code_not_documentation(tmp_path):
    from torchdyn_arm.aot import _code_digest

    def digest(text):
        path = tmp_path / "kernel.py"
        path.write_text(text)
        return _code_digest(str(path))

    base = digest('"""A module."""\n\n\ndef f(x):\n    """Twice x."""\n    return 2 * x\n')
    # docstrings, comments and layout edited: the same package
    assert digest('"""Another text."""\n# a comment\ndef f(x):\n    """Two times x."""\n\n    return 2 * x  # why\n') \
        == base
    assert digest('"""A module."""\n\n\ndef f(x):\n    """Twice x."""\n    return 3 * x\n') != base
    # a string that is the function's value is code, not its docstring
    assert digest('def f(x):\n    return "Twice x."\n') != digest('def f(x):\n    "Twice x."\n')


def test_every_system_validates_at_one_boundary():
    """The input checks of the chains and the floating systems live in boundary.py; no model defines its own
    ``_validate`` or borrows another class's."""
    from torchdyn_arm.boundary import Boundary
    from torchdyn_arm.floating import FloatingSystem
    from torchdyn_arm.serial import SerialChain

    assert issubclass(SerialChain, Boundary) and issubclass(FloatingSystem, Boundary)
    for p in PACKAGE.glob("*.py"):
        src = p.read_text()
        defines = any(isinstance(n, ast.FunctionDef) and n.name == "_validate" for n in ast.walk(ast.parse(src)))
        borrows = "_validate = " in src
        assert p.name == "boundary.py" or not (defines or borrows), f"{p.name} defines or borrows a _validate"


def test_modules_and_classes_stay_small():
    """A reader takes in one module or class at a time: no module of the library or its envs over 400 lines and
    no class over 250 (docstrings included); a module that grows splits by what it holds (serial/planar/spatial,
    floating_system/rigid_body/floating_base, regressor/identification, envs step/core)."""
    roots = (PACKAGE, PACKAGE.parent / "envs")
    for path in (p for root in roots for p in root.rglob("*.py")):
        src = path.read_text()
        assert len(src.splitlines()) <= 400, f"{path.name}: {len(src.splitlines())} lines"
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.ClassDef):
                size = node.end_lineno - node.lineno + 1
                assert size <= 250, f"{path.name}: class {node.name} has {size} lines"


def test_the_step_drivers_go_through_the_dispatcher():
    """The integrators, the fits, the environments and the training scripts step a system through
    torchdyn_arm.kernels only: none of them imports a DEL kernel module (fused, fused_rigid, fused_floating)."""
    kernel_modules = {"fused", "fused_rigid", "fused_floating"}
    drivers = [PACKAGE / f"{m}.py" for m in ("integrators", "kernel_steps", "stepping", "rk4", "adjoint", "fitting",
                                              "shooting", "identification", "newton")]
    drivers += sorted((PACKAGE.parent / "envs").glob("*.py")) + sorted((PACKAGE.parent / "train").glob("*.py"))
    for path in drivers:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = {(node.module or "").rsplit(".", 1)[-1]} | {a.name for a in node.names}
            elif isinstance(node, ast.Import):
                names = {a.name.rsplit(".", 1)[-1] for a in node.names}
            else:
                continue
            assert not names & kernel_modules, f"{path.name} imports {sorted(names & kernel_modules)}"
