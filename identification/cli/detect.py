"""``ta40-calib detect IMAGES.csv --target SPEC --out DIR``: targets found in images
(:mod:`identification.images`); the command itself lives with the images package."""

from __future__ import annotations

from ..images.command import register, run

__all__ = ["register", "run"]
