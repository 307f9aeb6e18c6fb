"""The bake must not hold the GIL for long: a worker's Dramatiq consumer (the broker's heartbeats), its lease
heartbeat and its cancel checks are Python threads beside the bake. So every numba kernel that Python code calls
is compiled with nogil=True; kernels called only from other kernels need not be, nor scalar helpers made to be
inlined (inline="always"), which Python may call for one number. Checked statically on baker/."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BAKER = ROOT / "baker"


def _jit_options(fn: ast.FunctionDef) -> dict | None:
    for dec in fn.decorator_list:
        call = dec if isinstance(dec, ast.Call) else None
        target = call.func if call else dec
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", None)
        if name in ("njit", "jit"):
            opts = {kw.arg: getattr(kw.value, "value", None) for kw in (call.keywords if call else [])}
            if name == "jit" and not opts.get("nopython"):
                continue
            return opts
    return None


def _modules():
    for path in sorted(BAKER.rglob("*.py")):
        yield path, ast.parse(path.read_text(), filename=str(path))


def test_every_kernel_python_calls_releases_the_gil():
    kernels = {}  # (module stem, name) -> options
    for path, tree in _modules():
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and (opts := _jit_options(node)) is not None:
                kernels[(path.stem, node.name)] = opts
    assert kernels, "no numba kernels found in baker/"
    holding = []
    for path, tree in _modules():
        local = {name for (mod, name) in kernels if mod == path.stem}
        imported = {}
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                for alias in node.names:
                    key = (node.module.split(".")[-1], alias.name)
                    if key in kernels:
                        imported[alias.asname or alias.name] = key
        for node in ast.walk(tree):
            if not isinstance(node, ast.FunctionDef) or _jit_options(node) is not None:
                continue  # calls inside kernels run without the GIL already
            for call in ast.walk(node):
                if isinstance(call, ast.Call) and isinstance(call.func, ast.Name):
                    name = call.func.id
                    key = (path.stem, name) if name in local else imported.get(name)
                    opts = kernels.get(key) if key is not None else None
                    if opts is not None and not opts.get("nogil") and opts.get("inline") != "always":
                        holding.append(f"{path.relative_to(ROOT)}:{call.lineno} {node.name}() calls {key[1]} "
                                       "(no nogil=True)")
    assert not holding, "\n".join(holding)
