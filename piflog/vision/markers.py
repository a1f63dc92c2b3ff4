"""The markers' OpenCV side: the ArUco dictionary a :class:`~piflog.scene.MarkerConfig` names.

The markers file itself (dictionary, sizes, which id is which marker) is part of the scene
description, :class:`piflog.scene.MarkerConfig`, in the core layer.
"""

from __future__ import annotations

import functools

import cv2

from piflog.scene import MarkerConfig


@functools.cache
def _dictionary(name: str) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def aruco_dictionary(markers: MarkerConfig) -> cv2.aruco.Dictionary:
    """The predefined ArUco dictionary of the markers (checked against OpenCV's names when the
    config was made)."""
    return _dictionary(markers.dictionary)
