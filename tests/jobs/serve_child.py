"""A `moldclean serve`-like child process for crash tests: the real app and lifespan under
uvicorn (one worker, the same ``run_server`` as ``moldclean serve``: SIGTERM/SIGINT → graceful
shutdown, exit 0) with test settings given as JSON. Usage: serve_child.py SETTINGS.json DATA PORT
"""
import json
import sys

from app.config.settings import parse_settings
from app.main import create_app, run_server

if __name__ == "__main__":  # the planner's spawned worker re-imports this file
    settings = parse_settings(json.loads(open(sys.argv[1]).read()))
    started = run_server(create_app(settings, sys.argv[2], bind_host="127.0.0.1"), "127.0.0.1",
                         int(sys.argv[3]), log_level="warning", settings=settings)
    sys.exit(0 if started else 1)
