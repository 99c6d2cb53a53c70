"""The plain records that sources produce and geometry consumes (neither imports the other)."""

from __future__ import annotations

import dataclasses

from shapely.geometry.base import BaseGeometry


@dataclasses.dataclass
class BuildingRecord:
    """One building or building part as the source states it; geometry in lon/lat."""

    id: str
    footprint: BaseGeometry
    height_m: float | None = None
    min_height_m: float | None = None
    levels: float | None = None
    min_level: float | None = None
    building_class: str | None = None
    is_part: bool = False
    has_parts: bool = False
    facade_material: str | None = None
    roof_material: str | None = None
    roof_shape: str | None = None


@dataclasses.dataclass
class SurfaceRecord:
    """A ground-cover feature; geometry in lon/lat.

    ``kind`` is ``water``, ``sea`` (water at 0 m), ``vegetation``, ``pavement`` (areas),
    ``road`` (lines, buffered later by ``width_m`` or a class default) or ``coastline``
    (land on the left).
    """

    id: str
    kind: str
    geometry: BaseGeometry
    road_class: str | None = None
    width_m: float | None = None
    lanes: float | None = None
    road_surface: str | None = None
