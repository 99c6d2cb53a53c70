"""Diffraction on mesh measurement surfaces: a version-gated correction of Sionna RT's own solver.

In sionna-rt 2.2.0, ``RadioMapSolver._evaluate_first_order_diffraction`` loses diffracted paths
on a mesh measurement surface in two places (docs/sionna-mesh-diffraction-bug.md):

1. the visibility ray ``vis_ray2 = spawn_ray_to(p, p + ko)`` is finite, |ko| = 1 m long, so only
   surface within 1 m of the wedge is ever reached; ``spawn_ray_towards`` (same arguments) is
   the infinite ray the code means;
2. the diffracted ray ``ray_mp = spawn_ray_towards(q, q + ko, ne)`` offsets its origin along the
   wedge's outer bisector ``ne`` with the sign of ``ko . ne``: for directions into the shadow
   side (``ko . ne < 0``) the origin moves inside the wedge and the ray hits the wedge's own face
   at once. Offsetting along ``ko`` itself (``n=ko``) keeps the ray and only moves its start.

The correction takes the installed method's own source, checks that it is the source we
measured, makes those two edits and binds the result to one solver instance. Nothing of Sionna's
is copied here or changed globally; any other source is refused (``solver`` returns None and
owrt refuses diffraction as before). The planar branch of the method is untouched: it does not
use either ray's offset or length.
"""

from __future__ import annotations

import ast
import hashlib
import inspect
import linecache
import textwrap
import types

# sha256 of the dedented source of RadioMapSolver._evaluate_first_order_diffraction we checked
CHECKED_SOURCES = {"2.2.0": "d89931c25dbe78540084f62cff155dcea7552ef3ed79c9b0fb8d4e7a0750047b"}
_fixed: dict[str, types.FunctionType] = {}


def _source():
    from sionna.rt.radio_map_solvers import radio_map_solver as module

    return module, textwrap.dedent(inspect.getsource(module.RadioMapSolver._evaluate_first_order_diffraction))


def source_sha256() -> str:
    """sha256 of the installed sionna-rt's ``_evaluate_first_order_diffraction`` source."""
    return hashlib.sha256(_source()[1].encode()).hexdigest()


class _MeshDiffractionRays(ast.NodeTransformer):
    """The two edits of the module docstring; ``edits`` counts what was changed."""

    edits = 0

    def visit_Assign(self, node: ast.Assign) -> ast.Assign:
        target = [getattr(t, "id", None) for t in node.targets]
        call = node.value
        name = getattr(getattr(call, "func", None), "id", None) if isinstance(call, ast.Call) else None
        if target == ["vis_ray2"] and name == "spawn_ray_to" and len(call.args) == 2:
            call.func = ast.Name("spawn_ray_towards", ast.Load())
            self.edits += 1
        elif (
            target == ["ray_mp"]
            and name == "spawn_ray_towards"
            and len(call.args) == 3
            and getattr(call.args[2], "id", None) == "ne"
        ):
            call.args[2] = ast.Name("ko", ast.Load())
            self.edits += 1
        return node


def _fixed_method(version: str) -> types.FunctionType | None:
    if version in _fixed:
        return _fixed[version]
    module, source = _source()
    if hashlib.sha256(source.encode()).hexdigest() != CHECKED_SOURCES.get(version):
        return None
    tree = ast.parse(source)
    transformer = _MeshDiffractionRays()
    tree = ast.fix_missing_locations(transformer.visit(tree))
    if transformer.edits != 2:
        return None
    filename = f"<owrt mesh-diffraction fix of sionna-rt {version} RadioMapSolver._evaluate_first_order_diffraction>"
    text = ast.unparse(tree) + "\n"
    linecache.cache[filename] = (len(text), None, text.splitlines(True), filename)  # @dr.syntax reads it back
    namespace: dict = {}
    exec(compile(text, filename, "exec"), module.__dict__, namespace)
    _fixed[version] = namespace["_evaluate_first_order_diffraction"]
    return _fixed[version]


def solver():
    """A ``sionna.rt.RadioMapSolver`` whose mesh diffraction is corrected, or None when the
    installed sionna-rt is not a version whose code we checked."""
    from importlib.metadata import version

    import sionna.rt

    method = _fixed_method(version("sionna-rt"))
    if method is None:
        return None
    result = sionna.rt.RadioMapSolver()
    result._evaluate_first_order_diffraction = types.MethodType(method, result)
    return result
