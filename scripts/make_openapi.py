"""Write openapi/openapi.json from the app (a test fails when it drifts); ``--check`` only compares."""

import json
import sys
from pathlib import Path

from service.app import create_app
from service.settings import Settings

ROOT = Path(__file__).resolve().parents[1]

if __name__ == "__main__":
    spec = create_app(Settings(data_dir=ROOT / ".cache" / "openapi-check")).openapi()
    text, target = json.dumps(spec, indent=2, sort_keys=True) + "\n", ROOT / "openapi" / "openapi.json"
    if "--check" not in sys.argv[1:]:
        target.write_text(text)
    elif target.read_text() != text:
        sys.exit(f"{target} has drifted from the app: run scripts/make_openapi.py")
