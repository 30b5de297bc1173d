"""Hydra configs of the training CLI (a package so that Hydra can find them by module)."""
