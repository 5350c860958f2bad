"""Shared test settings."""

from hypothesis import settings

# Derandomised: CI explores the same examples every run, so a red build is reproducible.
settings.register_profile("footlab", derandomize=True, print_blob=True)
settings.load_profile("footlab")
