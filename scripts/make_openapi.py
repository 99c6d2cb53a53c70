"""Write openapi/openapi.json from the app (a test fails when it drifts)."""

import json
from pathlib import Path

from service.app import create_app
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]

if __name__ == "__main__":
    spec = create_app(Settings(data_dir=ROOT / ".cache" / "openapi-check")).openapi()
    (ROOT / "openapi" / "openapi.json").write_text(json.dumps(spec, indent=2, sort_keys=True) + "\n")
