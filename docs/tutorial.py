# %% [markdown]
# # owrt tutorial: a terrain-following radio map of La Condamine, Monaco
#
# Ten steps from a place to a georeferenced radio map: load, inspect materials and provenance,
# preview, place a transmitter, solve a terrain-following radio map, look at its CDF and its map,
# compare four environments cell by cell, and put the result back on the globe.
#
# The fidelity knobs are variables near the top (rays per transmitter, cell size, ray-tracing depth,
# diffraction), each also set by an environment variable: `OWRT_TUTORIAL_SAMPLES`,
# `OWRT_TUTORIAL_CELL_SIZE`, `OWRT_TUTORIAL_MAX_DEPTH` and `OWRT_TUTORIAL_DIFFRACTION` (0 or 1). The defaults
# are tutorial fidelity (a GPU makes 1e8 rays per transmitter quick); the test suite runs this same
# file with 1e5 rays and 10 m cells. The real data is found through `OWRT_TEST_DATA` (else
# `../shared/data` or `../../shared/data`). Scenes are cached under `OWRT_SCENE_CACHE_ROOT`
# (default `.cache/scenes`). In Jupyter the figures show inline; `python docs/tutorial.py` only
# writes them to `OWRT_TUTORIAL_OUT` (default `tutorial-output`).

# %%
import json
import os
from pathlib import Path

import matplotlib

try:
    from IPython import get_ipython

    INLINE = get_ipython() is not None  # in Jupyter the figures also show inline
except ImportError:
    INLINE = False
if not INLINE:
    matplotlib.use("Agg")  # `python docs/tutorial.py`: headless, the figures go to files only
import matplotlib.pyplot as plt
import numpy as np
import rasterio

from owrt import radio, radiomap, rt

SAMPLES_PER_TX = int(float(os.environ.get("OWRT_TUTORIAL_SAMPLES", "1e7")))
CELL_SIZE_M = float(os.environ.get("OWRT_TUTORIAL_CELL_SIZE", "2"))
MAX_DEPTH = int(os.environ.get("OWRT_TUTORIAL_MAX_DEPTH", "3"))
DIFFRACTION = os.environ.get("OWRT_TUTORIAL_DIFFRACTION", "1") == "1"  # first-order diffraction, as owrt defaults
DEVICE = os.environ.get("OWRT_TUTORIAL_DEVICE", "auto")
OUT = Path(os.environ.get("OWRT_TUTORIAL_OUT", "tutorial-output"))
LOOK_IN = (
    [Path(os.environ["OWRT_TEST_DATA"])]
    if os.environ.get("OWRT_TEST_DATA")
    else [Path("../shared/data"), Path("../../shared/data")]
)
DATA = next((p for p in LOOK_IN if p.exists()), None)
if DATA is None:
    raise FileNotFoundError(
        "the tutorial's data was not found: set OWRT_TEST_DATA to the shared data "
        f"folder (looked in {', '.join(str(p.resolve()) for p in LOOK_IN)})"
    )
OUT.mkdir(parents=True, exist_ok=True)
PLACE = {"latitude": 43.7360, "longitude": 7.4190, "radius_m": 250.0}
SOURCES = {
    "buildings": DATA / "monaco" / "monaco-latest.osm.pbf",
    "terrain_source": DATA / "monaco" / "N43E007.hgt.zip",
    "terrain_resolution_m": 1.0,
}
TX = {"name": "tx", "latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0, "power_dbm": 30.0}
# one radio request (validated before any work): the CLI, the service and plans make their maps with it too
REQUEST = radio.make_request(
    [TX],
    frequency_hz=3.5e9,
    cell_size_m=CELL_SIZE_M,
    rx_height_m=1.5,
    samples_per_tx=SAMPLES_PER_TX,
    max_depth=MAX_DEPTH,
    diffraction=DIFFRACTION,
    seed=1,
)


def show(name):
    """In Jupyter, show the figure written to OUT / name inline; a script run keeps only the file."""
    if INLINE:
        from IPython.display import Image, display

        display(Image(filename=str(OUT / name)))


# %% [markdown]
# ## 1. Load the scene
# `load_scene` compiles the place once (buildings on SRTM terrain, ground split by OSM land
# use) and returns a plain `sionna.rt.Scene`.

# %%
scene = rt.load_scene(**PLACE, **SOURCES, device=DEVICE)
print("scene directory:", rt.scene_path(scene))

# %% [markdown]
# ## 2. Materials and provenance

# %%
for name, obj in sorted(scene.objects.items()):
    print(f"{name:20s} {obj.radio_material.name}")
provenance = json.loads((rt.scene_path(scene) / "provenance.json").read_text())
info = rt.scene_info(scene)["provenance"]
print("attribution:", "; ".join(provenance["attribution"]))
print("licences:", ", ".join(provenance["licences"]))
print(
    "buildings:",
    info["exported_building_count"],
    "exported,",
    info["boundary_excluded_building_count"],
    "excluded at the square's edge",
)
for warning in info["warnings"]:
    print("warning:", warning)

# %% [markdown]
# ## 3. Preview
# In a notebook `scene.preview()` opens an interactive view; here we render a still.

# %%
import sionna.rt  # noqa: E402 - a notebook cell imports what it first uses

camera = sionna.rt.Camera(position=[-350, -450, 350], look_at=[0, 0, 0])
scene.render_to_file(camera=camera, filename=str(OUT / "preview.png"), resolution=(480, 360), num_samples=16)
show("preview.png")

# %% [markdown]
# ## 4. A transmitter by latitude, longitude and height above the ground, and 5. a terrain-following radio map
# `radio.solve` places the request's transmitters (`REQUEST` above) and solves: the measurement
# surface is draped 1.5 m above the modelled ground, and Sionna's own `RadioMapSolver` fills it.

# %%
scene, radio_map = radio.solve(REQUEST, scene)
tx = scene.transmitters["tx"]
x, y, z = (float(np.asarray(c)[0]) for c in (tx.position.x, tx.position.y, tx.position.z))
ground_z = float(rt.terrain_elevation(scene, x, y)[0])
print(f"transmitter at east {x:.1f} m, north {y:.1f} m, z {z:.1f} m; ground at {ground_z:.1f} m")
geotiff = radiomap.write_geotiff(scene, radio_map, OUT / "path_gain.tif")
stats = radiomap.statistics(scene, radio_map)["bands"]["tx"]
print(f"covered {stats['covered_fraction']:.1%} of the cells outside buildings, median {stats['median']:.1f} dB")

# %% [markdown]
# ## 6. CDF and 7. top-down map

# %%
itu = radiomap.raster(scene, radio_map)
values = itu.values_db[0][np.isfinite(itu.values_db[0])]
fig, ax = plt.subplots(figsize=(6, 4))
ax.plot(np.sort(values), np.linspace(0, 1, values.size), color="black")
ax.set_xlabel("path gain [dB]")
ax.set_ylabel("fraction of covered cells")
ax.grid(True, alpha=0.3)
fig.tight_layout()
fig.savefig(OUT / "cdf.png")
plt.close(fig)
show("cdf.png")
radiomap.write_png(scene, radio_map, OUT / "map.png")
show("map.png")

# %% [markdown]
# ## 8. Four environments and 9. their per-cell differences
# The same transmitter (by latitude, longitude and height above ground) and solver settings in:
# ITU materials, uniform concrete, flat terrain, and no buildings.

# %%
environments = {
    "ITU materials": itu,
    "uniform concrete": {"material_profile": "uniform"},
    "flat terrain": {"terrain": "flat"},
    "no buildings": {"buildings": "none", "surfaces": SOURCES["buildings"]},
}
rasters = {}
for label, changes in environments.items():
    if isinstance(changes, radiomap.Raster):
        rasters[label] = changes
        continue
    other = rt.load_scene(**PLACE, **{**SOURCES, **changes}, device=DEVICE)
    rasters[label] = radiomap.raster(*radio.solve(REQUEST, other))
reference = rasters["ITU materials"].values_db[0]
fig, axes = plt.subplots(1, 4, figsize=(16, 4))
for ax, (label, data) in zip(axes, rasters.items()):
    band = data.values_db[0]
    if label == "ITU materials":
        image = ax.imshow(band, origin="lower", cmap="viridis")
        fig.colorbar(image, ax=ax, label="path gain [dB]")
    else:
        both = np.isfinite(band) & np.isfinite(reference)
        difference = np.where(both, band - reference, np.nan)
        print(
            f"{label:18s} minus ITU: median {np.nanmedian(difference):+.2f} dB, "
            f"95% of |difference| below {np.nanpercentile(np.abs(difference), 95):.1f} dB, "
            f"covered {np.isfinite(band).mean():.1%} vs {np.isfinite(reference).mean():.1%}"
        )
        image = ax.imshow(difference, origin="lower", cmap="RdBu_r", vmin=-20, vmax=20)
        fig.colorbar(image, ax=ax, label="difference to ITU [dB]")
    ax.set_title(label)
    ax.set_axis_off()
fig.tight_layout()
fig.savefig(OUT / "environments.png")
plt.close(fig)
show("environments.png")

# %% [markdown]
# ## 10. Back on the map: the strongest cell and the raster's bounds

# %%
frame = rt.scene_frame(scene)
strongest = int(np.nanargmax(reference))
east, north = itu.layout.grid().cell_centres()
lon, lat, _ = frame.to_geographic(east[strongest], north[strongest])
print(f"strongest cell: {np.nanmax(reference):.1f} dB at {lat:.6f} N, {lon:.6f} E")
west, south, east_deg, north_deg = radiomap.bounds_lonlat(scene, radio_map)
print(f"raster bounds: {south:.6f}..{north_deg:.6f} N, {west:.6f}..{east_deg:.6f} E")
with rasterio.open(geotiff) as dataset:
    row, col = dataset.index(*radiomap.file_crs_transformer(geotiff).transform(lon, lat))
    assert dataset.read(1)[row, col] == np.nanmax(reference), "the GeoTIFF holds the same cell"
print("the GeoTIFF agrees at that point")
