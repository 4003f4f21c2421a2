"""The experiment configs shipped with gexplore (one TOML per experiment), read through
``importlib.resources.files("gexplore.configs")``; installed as ``gexplore.configs``."""
