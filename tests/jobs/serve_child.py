"""A `moldclean serve`-like child process for crash tests: the real app and lifespan under
uvicorn (one worker) with test settings given as JSON. Usage: serve_child.py SETTINGS.json DATA PORT
"""
import json
import sys

import uvicorn

from app.main import create_app
from app.settings import parse_settings

if __name__ == "__main__":  # the planner's spawned worker re-imports this file
    settings = parse_settings(json.loads(open(sys.argv[1]).read()))
    uvicorn.run(create_app(settings, sys.argv[2]), host="127.0.0.1", port=int(sys.argv[3]),
                workers=1, log_level="warning", lifespan="on")
