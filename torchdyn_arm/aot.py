"""Ahead-of-time compiled kernels: the fused kernels exported once per signature, compiled by AOTInductor into
a package on disk, and called through its C++ runner.

Why not ``torch.compile`` at each call: its per-call machinery (dynamo's guards, the autograd wrappers, a
Python wrapper that allocates every buffer) costs many times the kernel itself at batch 1, where the
AOTInductor runner does that work in C++. Its packages are also a persistent cache: a package loads in
milliseconds, where a warm ``torch.compile`` re-traces (``benchmarks/bench_compile.py`` measures both).

A *signature* is what a package is specialized on: the kernel, its static arguments (anything that is not a
tensor, a Python float, a tuple/list of them or None: chain :class:`~torchdyn_arm.structure.Structure`, iteration
count, env settings; all baked into the code; floats such as the step size become 0-d tensor inputs), per
tensor argument its dtype, device, rank and which dims have size 1, and whether it is batched (``batch``).
Every other dim is dynamic (``Dim.AUTO``: the trace makes static what the code unrolls over, the batch
stays symbolic), so one package serves every batch size > 1; batch 1 gets its own, as in ``torch.compile``.
Packages live under :func:`cache_dir`, named by a hash of the signature, the torch version and the code of the
modules that define the kernels (editing their code invalidates the cache; editing docstrings or comments does
not).

Kernels take no gradients (the callers pass detached tensors and attach implicit gradients themselves).

**No call waits on the compiler** (:func:`background_enabled`, on unless ``TORCHDYN_ARM_BACKGROUND_COMPILE=0``):
the first call of a signature without a package starts a worker process that builds it
(:mod:`torchdyn_arm.workers`) and is served by the kernel's eager code, the same code on tensors; every later
call checks whether the package is on disk and switches to it when it is. While its workers build, the process
runs on one intra-op thread fewer than the machine's cores (restored afterwards), leaving the compiler a core.
Long jobs that would run much slower
eagerly than they wait (a fit) pass ``wait=True``, and :func:`foreground` makes every build in its block
synchronous (``python -m torchdyn_arm.precompile`` uses it).
"""

from __future__ import annotations

import ast
import contextlib
import hashlib
import inspect
import os
import sys
import time
import warnings

import torch

from . import workers
from .workers import background_enabled, foreground, pending, wait_for_builds

__all__ = ["call", "compiled", "compile_enabled", "background_enabled", "foreground", "pending", "wait_for_builds",
           "cache_dir", "is_built", "build"]

_ENV_FLAG = "TORCHDYN_ARM_COMPILE"
# inductor's default caps a fused kernel at 64 nodes; the unrolled step is a few hundred pointwise nodes, and one
# loop over the batch is faster than several that store their intermediates between them
_OPTIONS = {"max_fusion_size": 100_000, "cpp.enable_loop_tail_vec": False}


#: g++'s optimization level for a batch-1 package's kernels (inductor passes -O3 to every kernel): its straight-line
#: code runs as fast at -O2 and compiles several times faster (the env step's: 34 s against 161 s of g++); a
#: batched package keeps -O3, whose vectorized loops ran ~3x faster at batch 1024 (docs/performance.md)
BATCH1_OPT_LEVEL = "O2"


@contextlib.contextmanager
def _kernel_opt_level(level: str | None):
    """Inductor's kernel compile at ``level`` instead of -O3 (its wrapper keeps its own -O1; None: unchanged); a
    torch without the hook compiles as it would."""
    from torch._inductor import cpp_builder

    original = getattr(cpp_builder, "_get_optimization_cflags", None)
    if original is None or level is None:
        yield
        return

    def flags(*args, **kwargs):
        cflags, ldflags = original(*args, **kwargs)
        return [level if f == "O3" else f for f in cflags], ldflags

    cpp_builder._get_optimization_cflags = flags
    try:
        yield
    finally:
        cpp_builder._get_optimization_cflags = original


def _options(batch: int) -> dict:
    """Inductor settings of a package. A batched one gets ``cpp.dynamic_threads``: otherwise inductor decides
    whether to parallelize from the example's batch size, and a package first exported at batch 7 stayed
    single-threaded for every later batch. A batch-1 package gets no OpenMP region: waking the threads costs
    more than the batch-1 kernel gains from them; and its kernels compile at :data:`BATCH1_OPT_LEVEL` (the key
    ``opt_level``, which :func:`build` takes out before inductor sees the options)."""
    if batch > 1:
        return {**_OPTIONS, "cpp.dynamic_threads": True}
    return {**_OPTIONS, "cpp.dynamic_threads": False, "opt_level": BATCH1_OPT_LEVEL}


_PACKAGES: dict = {}  # package path -> (run, unflatten)
_RUNNERS: dict = {}  # the exact shapes of a call -> its package's (run, unflatten)
_BROKEN: list = []  # exceptions of failed compiles: after one, the process stays eager


class _Slot:
    """Placeholder of a tensor argument in an argument template."""

    def __repr__(self) -> str:
        return "<tensor>"

    def __reduce__(self):  # unpickled as the module's own placeholder: templates are compared with ``is _T``
        return "_T"


_T = _Slot()


def compile_enabled() -> bool:
    """Whether fused kernels are compiled: on unless the environment variable ``TORCHDYN_ARM_COMPILE`` is ``0``
    (then the library runs its general eager code, with the same answers), and not after a failed compile in
    this process."""
    return os.environ.get(_ENV_FLAG, "1").lower() not in ("0", "false", "no", "off") and not _BROKEN


def cache_dir() -> str:
    """Where compiled packages are kept: ``$TORCHDYN_ARM_CACHE_DIR``, else ``torchdyn_arm/`` in inductor's cache
    directory (``$TORCHINDUCTOR_CACHE_DIR``, by default ``/tmp/torchinductor_<user>``). Delete it to recompile."""
    env = os.environ.get("TORCHDYN_ARM_CACHE_DIR")
    if env:
        return env
    from torch._inductor.runtime.cache_dir_utils import cache_dir as inductor_cache

    return os.path.join(inductor_cache(), "torchdyn_arm")


def _flatten(args, tensors: list):
    """The argument template of the tuple ``args``: tensors and Python floats (step sizes) replaced by
    :data:`_T` (and appended to ``tensors``), plain tuples and lists recursed into, everything else (ints,
    bools, NamedTuples of settings) kept: static."""
    out = []
    for x in args:
        if isinstance(x, torch.Tensor) or type(x) is float:
            tensors.append(x)
            out.append(_T)
        elif type(x) is tuple or type(x) is list:
            out.append(type(x)(_flatten(x, tensors)))
        else:
            out.append(x)
    return tuple(out)


_SCALARS: dict = {}


def _tensor_args(tensors: list) -> list:
    """``tensors`` with Python floats as 0-d float64 tensors on the device of the tensors: a new step size runs
    the same package (the float64 scalar does not promote float32 tensors)."""
    device = None
    for t in tensors:
        if isinstance(t, torch.Tensor):
            device = t.device
            break
    out = []
    for t in tensors:
        if type(t) is float:
            key = (t, device)
            s = _SCALARS.get(key)
            if s is None:
                s = _SCALARS[key] = torch.tensor(t, dtype=torch.float64, device=device)
            t = s
        out.append(t)
    return out


def _fill(template, it):
    if template is _T:
        return next(it)
    if type(template) is tuple or type(template) is list:
        return type(template)(_fill(e, it) for e in template)
    return template


class _Kernel(torch.nn.Module):
    """``fn`` with its static arguments bound: ``forward(tensors)`` takes the flat list of tensor arguments."""

    def __init__(self, fn, template):
        super().__init__()
        self.fn, self.template = fn, template

    def forward(self, tensors):
        return self.fn(*_fill(self.template, iter(tensors)))


_SOURCE_DIGESTS: dict = {}


#: the modules every kernel's code may come from, besides the kernel's own module and the ``fused*.py`` ones
KERNEL_SOURCES = ("algebra.py", "attitude.py", "joints.py", "kernels.py", "residual.py", "solver.py", "structure.py")


def _code_digest(path: str) -> str:
    """Digest of a module's code: its syntax tree without docstrings (and so without comments or layout), so
    that editing documentation never invalidates a compiled package."""
    with open(path, "rb") as fh:
        tree = ast.parse(fh.read())
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and body
                and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
                and isinstance(body[0].value.value, str)):
            node.body = body[1:]
    return hashlib.sha256(ast.dump(tree).encode()).hexdigest()


def _source_digest(fn) -> str:
    """Digest of the code of the modules the kernel comes from (its own module, the ``fused*.py`` modules, the
    :mod:`torchdyn_arm.algorithms` package and :data:`KERNEL_SOURCES`)."""
    here = os.path.dirname(__file__)
    algorithms = os.path.join(here, "algorithms")
    files = {inspect.getsourcefile(fn), *(os.path.join(here, f) for f in os.listdir(here)
                                          if (f.startswith("fused") and f.endswith(".py")) or f in KERNEL_SOURCES),
             *(os.path.join(algorithms, f) for f in os.listdir(algorithms) if f.endswith(".py"))}
    h = hashlib.sha256()
    for f in sorted(files):
        if f not in _SOURCE_DIGESTS:
            _SOURCE_DIGESTS[f] = _code_digest(f)
        h.update(_SOURCE_DIGESTS[f].encode())
    return h.hexdigest()


def _package_path(fn, template, tsig, options) -> str:
    text = repr((torch.__version__, fn.__module__, fn.__qualname__, template, tsig, options, _source_digest(fn)))
    name = f"{fn.__name__}-{hashlib.sha256(text.encode()).hexdigest()[:24]}.pt2"
    return os.path.join(cache_dir(), name)


def build(fn, template, tensors: list, path: str, label, options) -> None:
    """Export ``fn`` on the example ``tensors`` (the argument ``template``'s tensors, each non-1 dim dynamic) and
    compile it with inductor's ``options`` into the package ``path`` (here, or in a worker process)."""
    print(f"torchdyn_arm: compiling {fn.__name__} for {label} (once per structure, dtype, device and batch size "
          f"1 or more; the package is kept in {cache_dir()})", file=sys.stderr, flush=True)
    dims = [{i: torch.export.Dim.AUTO for i, s in enumerate(t.shape) if s > 1} or None for t in tensors]
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)  # torch-internal deprecations printed while exporting
        ep = torch.export.export(_Kernel(fn, template), (list(tensors),), dynamic_shapes=(dims,), strict=False)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        tmp = f"{path[:-4]}.{os.getpid()}.tmp.pt2"  # written aside, then renamed: a reader never sees half a file
        configs = dict(options)
        with _kernel_opt_level(configs.pop("opt_level", None)):
            torch._inductor.aoti_compile_and_package(ep, package_path=tmp, inductor_configs=configs)
        os.replace(tmp, path)


def _load(path: str, device: torch.device):
    index = device.index if device.type != "cpu" and device.index is not None else -1
    model = torch._inductor.aoti_load_package(path, device_index=index)
    out_spec = torch.utils._pytree.treespec_loads(model.loader.get_call_spec()[1])
    run = model.loader.run
    if out_spec.is_leaf():
        return run, lambda flat: flat[0]
    if out_spec.type is tuple and all(c.is_leaf() for c in out_spec.children()):
        return run, tuple
    return run, lambda flat: torch.utils._pytree.tree_unflatten(flat, out_spec)


def _signature_path(fn, template, tensors: list, batch: int) -> str:
    tsig = tuple((t.dtype, t.device, tuple(s == 1 for s in t.shape)) for t in tensors)
    return _package_path(fn, template, tsig, _options(batch))


def is_built(fn, *args, batch: int = 2) -> bool:
    """Whether the package of ``fn(*args)``'s signature is loaded or on disk (a call would not compile)."""
    tensors: list = []
    template = _flatten(args, tensors)
    path = _signature_path(fn, template, _tensor_args(tensors), batch)
    return path in _PACKAGES or os.path.exists(path)


def _runner(fn, template, tensors: list, label, batch: int, wait: bool = True):
    """The loaded package of a call's signature: from memory, else from disk, else built — here (``wait`` or
    background compiling off) or by a worker process, in which case None until the package is on disk."""
    options = _options(batch)
    path = _signature_path(fn, template, tensors, batch)
    if path not in _PACKAGES:
        if not os.path.exists(path):
            if wait or not background_enabled():
                build(fn, template, [t.contiguous() for t in tensors], path, label, options)
            else:
                workers.start(fn, template, tensors, path, label, options)
                return None
        workers.forget(path)
        _PACKAGES[path] = _load(path, tensors[0].device)
    return _PACKAGES[path]


def compiled(fn, label, *args, batch: int = 2):
    """The compiled ``fn`` for calls shaped like ``fn(*args)``: a function of the flat list of the tensor
    arguments (in argument order, tuples flattened) returning what ``fn`` returns; None when compiling is off
    or fails (with :func:`call`'s warning). For a hot loop whose arguments keep their shapes (an env's step):
    it skips :func:`call`'s per-call signature lookup. While a worker builds the package (module docstring) it
    runs ``fn`` eagerly on the same arguments and switches to the package once it is on disk."""
    if not compile_enabled():
        return None
    tensors: list = []
    template = _flatten(args, tensors)
    tensors = _tensor_args(tensors)
    try:
        hit = _runner(fn, template, tensors, label, batch, wait=False)
    except Exception as exc:  # noqa: BLE001
        _failed(exc)
        return None
    if hit is not None:
        run, unflatten = hit
        return lambda flat: unflatten(run(flat))
    state = {"hit": None, "next": 0.0}

    def switching(flat):
        if state["hit"] is None and compile_enabled() and time.monotonic() >= state["next"]:
            state["next"] = time.monotonic() + 0.5  # look for the package twice a second at most
            try:
                state["hit"] = _runner(fn, template, tensors, label, batch, wait=False)
            except Exception as exc:  # noqa: BLE001
                _failed(exc)
        if state["hit"] is None:
            return fn(*_fill(template, iter(flat)))
        run, unflatten = state["hit"]
        return unflatten(run(flat))

    return switching


def _failed(exc: Exception) -> None:
    _BROKEN.append(exc)
    warnings.warn(f"torchdyn_arm: compiling the fused kernels failed ({type(exc).__name__}: {str(exc)[:300]}); "
                  "using eager code from now on (same results, slower)", RuntimeWarning, stacklevel=4)


def call(fn, label, *args, compile: bool = True, batch: int = 2, wait: bool = False):
    """``fn(*args)``, from its AOTInductor package when ``compile`` and :func:`compile_enabled`: built on the
    first call of a signature in any process (a one-line notice goes to stderr; seconds to minutes) — by a worker
    process while this call and the next ones run ``fn`` eagerly (:func:`background_enabled`; ``wait=True``
    builds it here first) — and loaded from :func:`cache_dir` in milliseconds afterwards. ``label`` names the
    kernel in the notice; ``batch`` is the call's batch size (1: a latency-first package without OpenMP
    regions). If compiling fails, warns once and runs ``fn`` eagerly from then on (the same code, so the same
    numbers)."""
    if not (compile and compile_enabled()):
        return fn(*args)
    tensors: list = []
    template = _flatten(args, tensors)
    tensors = _tensor_args(tensors)
    key = (fn, template, tuple((t.dtype, t.shape) for t in tensors), tensors[0].device)  # cheap, exact shapes
    hit = _RUNNERS.get(key)
    if hit is None:
        try:
            hit = _runner(fn, template, tensors, label, batch, wait=wait)
        except Exception as exc:  # noqa: BLE001 — a missing compiler toolchain must not break stepping
            _failed(exc)
            return fn(*args)
        if hit is None:  # a worker is building it
            return fn(*args)
        _RUNNERS[key] = hit
    run, unflatten = hit
    return unflatten(run([t if t.is_contiguous() else t.contiguous() for t in tensors]))
