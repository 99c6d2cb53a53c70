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


def scene_spec(settings: Settings, request: dict, max_radius_m: float | None = None):
    """The SceneSpec of a scene request (the job id is its key), in the service's radius limit unless
    ``max_radius_m`` is given."""
    from owrt.spec import make_spec

    options = dict(request)
    for name in ("buildings", "surfaces", "terrain_source"):
        if name in options:
            options[name] = resolve_sources(settings, name, options[name])
    return make_spec(**options, max_radius_m=max_radius_m or settings.max_radius_m)


def own_pattern(settings: Settings, field: str, entry: dict) -> dict:
    """``entry`` (a request, a transmitter or a sector; ``field`` names its pattern) with its pattern file
    resolved inside the source directory; a built-in pattern, or none, as it is."""
    from owrt import antennas

    if not antennas.is_file(entry.get("pattern")):
        return entry
    return {**entry, "pattern": resolve_sources(settings, field, entry["pattern"])[0]}


def radio_request(settings: Settings, request: dict):
    """The :class:`owrt.radio.RadioRequest` of a radio-map request (a RadioMapRequest's fields)."""
    from owrt.radio import make_request

    renamed = {"cell_size": "cell_size_m", "rx_height": "rx_height_m"}  # records queued before the rename
    options = {renamed.get(k, k): v for k, v in request.items() if k not in ("scene_id", "scene_path", "transmitters")}
    transmitters = [
        own_pattern(settings, f"transmitters.{i}.pattern", t) for i, t in enumerate(request["transmitters"])
    ]
    return make_request(transmitters, **own_pattern(settings, "pattern", options))


def points_request(settings: Settings, request: dict):
    """(the :class:`owrt.radio.RadioRequest`, the :class:`owrt.points.Point` tuple) of a points request."""
    from owrt.points import make_points

    radio = radio_request(settings, {k: v for k, v in request.items() if k not in ("points",)})
    return radio, make_points(request["points"])


def make_plan(settings: Settings, request: dict):
    """The :class:`owrt.plan.Plan` of a plan request (without its scene options), in this service's limits."""
    from owrt.errors import InvalidSpecError
    from owrt.plan import make_plan as plan_of

    arguments = own_pattern(settings, "pattern", {k: v for k, v in request.items() if k != "scene"})
    arguments["sites"] = [
        {**site, "sectors": [own_pattern(settings, f"sites.{i}.sectors.{k}.pattern", sector)
                             for k, sector in enumerate(site.get("sectors") or [])]}
        for i, site in enumerate(arguments["sites"])
    ]  # fmt: skip
    if len(arguments["sites"]) > settings.max_plan_sites:
        raise InvalidSpecError(
            "sites", f"{len(arguments['sites']):,} sites exceed this service's limit of {settings.max_plan_sites:,}"
        )
    return plan_of(**arguments, max_area_radius_m=settings.max_plan_radius_m, max_site_radius_m=settings.max_radius_m)


def site_jobs(settings: Settings, plan, scene_options: dict) -> list[dict]:
    """A job per site of ``plan``: its name, id (:func:`owrt.plan.site_key`) and request (the site's
    scene request, the site and the radio settings)."""
    from owrt.plan import site_arguments, site_key

    jobs = []
    for site in filter(plan.ray_traced, plan.sites):  # the others count through their far field only
        latitude, longitude = plan.site_centre(site)
        scene = {
            "latitude": latitude,
            "longitude": longitude,
            "radius_m": plan.site_radius_m,
            **scene_options,
        }
        spec = scene_spec(settings, scene)
        request = {"scene": scene, "site": site_arguments(site), "radio": plan.radio.arguments()}
        jobs.append({"name": site.name, "id": site_key(spec.directory_name, site, plan.radio), "request": request})
    return jobs
