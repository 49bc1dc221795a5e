"""Datasets: cameras, the one :class:`Dataset` type and the format loaders.

>>> from mi_claygs.data import load_dataset
>>> ds = load_dataset("data/clay_default")          # NeRF / NeRO / DTU / COLMAP, detected
>>> view = ds.train[0]
>>> rgb = view.rgb(linear=True, background=ds.background)   # [H, W, 3]
>>> sensor = view.camera.sensor()                            # a Mitsuba perspective sensor
"""

from __future__ import annotations

from .cameras import Camera, CameraError
from .dataset import Dataset, DatasetError, View
from .loaders import FORMATS, detect_format, load_dataset

__all__ = ["Camera", "CameraError", "Dataset", "DatasetError", "View", "FORMATS",
           "detect_format", "load_dataset"]
