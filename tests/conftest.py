"""Test-wide settings: headless pygame (the repository root is on sys.path through pytest's
``pythonpath`` setting in pyproject.toml, for the eval/ and train/ scripts)."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
