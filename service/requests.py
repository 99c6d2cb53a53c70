"""Requests as owrt arguments: the API checks them with these at submission, the worker runs them."""

from __future__ import annotations

from service.settings import Settings


def resolve_sources(settings: Settings, field: str, value):
    """Request-named local files resolved inside ``settings.source_dir`` (modes pass through), each
    once: they must exist, and building and surface layers must be files (a terrain source may be a
    directory of tiles)."""
    from owrt.errors import InvalidSpecError
    from owrt.spec import LAYER_MODES

    if isinstance(value, str) and value in LAYER_MODES:
        return value
    names = [value] if isinstance(value, str) else list(value)
    if settings.source_dir is None:
        raise InvalidSpecError(field, "this service takes no local source files: use 'auto' or 'none'")
    root = settings.source_dir.resolve()
    paths = []
    for name in names:
        try:
            path = (root / name).resolve()
            usable = path.is_file() or (field == "terrain_source" and path.is_dir() and path != root)
        except (ValueError, OSError) as exc:  # a NUL byte, a name too long
            raise InvalidSpecError(field, f"{name!r} is not a usable file name") from exc
        if not path.is_relative_to(root):
            raise InvalidSpecError(field, f"{name!r} lies outside the service's source directory")
        if not usable:
            kind = "a file or a directory of tiles below it" if field == "terrain_source" else "a file"
            raise InvalidSpecError(field, f"{name!r} is not {kind} in the service's source directory")
        if str(path) not in paths:
            paths.append(str(path))
    return tuple(paths)


def scene_spec(settings: Settings, request: dict):
    """The SceneSpec of a scene request (the job id is its key)."""
    from owrt.spec import make_spec

    options = dict(request)
    for name in ("buildings", "surfaces", "terrain_source"):
        if name in options:
            options[name] = resolve_sources(settings, name, options[name])
    return make_spec(**options, max_radius_m=settings.max_radius_m)
