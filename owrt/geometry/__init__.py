"""Pure geometry: footprints, extrusion, terrain mesh and ground classes (numpy + shapely)."""
