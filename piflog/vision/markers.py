"""The markers file: which ArUco dictionary, how big each marker is, which id is which marker.

::

    dictionary: DICT_4X4_50   # any cv2.aruco predefined dictionary
    size_m: 0.05              # side of the black square, metres
    ids: {m1: 1, m2: 2, m3: 3}  # M1 gripper, M2 crate top, M3 crate side
    sizes_m: {m3: 0.04}       # optional, per marker

The simulator writes the same file for its scene (:meth:`MarkerConfig.write`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import yaml

from piflog.errors import InputError

#: What the paper's markers are for.
ROLES = {"m1": "gripper", "m2": "crate top", "m3": "crate side"}


@dataclass(frozen=True)
class MarkerConfig:
    dictionary: str = "DICT_4X4_50"
    size_m: float = 0.05
    ids: dict[str, int] = field(default_factory=lambda: {"m1": 1, "m2": 2, "m3": 3})
    sizes_m: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not hasattr(cv2.aruco, self.dictionary) or not self.dictionary.startswith("DICT_"):
            raise InputError(
                f"markers dictionary {self.dictionary!r}: expected a cv2.aruco predefined name "
                "such as DICT_4X4_50"
            )
        if not self.size_m > 0:
            raise InputError(f"markers size_m {self.size_m!r}: expected a length > 0 in metres")
        if len(set(self.ids.values())) != len(self.ids):
            raise InputError(f"markers ids {self.ids}: each id may name one marker only")
        for name, size in self.sizes_m.items():
            if name not in self.ids:
                raise InputError(f"markers sizes_m: {name!r} is not one of ids {list(self.ids)}")
            if not size > 0:
                raise InputError(f"markers sizes_m {name}: {size!r}, expected > 0 metres")

    @property
    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    def name_of(self, marker_id: int) -> str:
        """The marker's frame name: ``marker_m1`` for a listed id, ``marker_<id>`` otherwise."""
        for name, listed in self.ids.items():
            if listed == marker_id:
                return f"marker_{name}"
        return f"marker_{marker_id}"

    def size_of(self, marker_id: int) -> float:
        for name, listed in self.ids.items():
            if listed == marker_id:
                return self.sizes_m.get(name, self.size_m)
        return self.size_m

    def id_of(self, name: str) -> int:
        """The id of ``m1`` (or ``marker_m1``)."""
        short = name.removeprefix("marker_")
        if short not in self.ids:
            raise InputError(f"marker {name!r}: expected one of {list(self.ids)}")
        return self.ids[short]

    def to_dict(self) -> dict[str, Any]:
        return {
            "dictionary": self.dictionary,
            "size_m": self.size_m,
            "ids": dict(self.ids),
            "sizes_m": dict(self.sizes_m),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, where: str = "markers") -> MarkerConfig:
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping with dictionary, size_m and ids")
        unknown = set(data) - {"dictionary", "size_m", "ids", "sizes_m"}
        if unknown:
            raise InputError(
                f"{where}: unknown key(s) {sorted(unknown)}; expected dictionary, size_m, ids, "
                "sizes_m"
            )
        try:
            ids = {str(k): int(v) for k, v in (data.get("ids") or {}).items()}
            sizes = {str(k): float(v) for k, v in (data.get("sizes_m") or {}).items()}
            size = float(data.get("size_m", 0.05))
        except (TypeError, ValueError, AttributeError):
            raise InputError(
                f"{where}: ids must map names to integers, size_m and sizes_m must be metres"
            ) from None
        if not ids:
            raise InputError(f"{where}: expected ids, e.g. {{m1: 1, m2: 2, m3: 3}}")
        return cls(
            dictionary=str(data.get("dictionary", "DICT_4X4_50")),
            size_m=size,
            ids=ids,
            sizes_m=sizes,
        )

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MarkerConfig:
        p = Path(path)
        try:
            data = yaml.safe_load(p.read_text("utf-8"))
        except FileNotFoundError:
            raise InputError(f"markers file {p}: not found") from None
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise InputError(
                f"markers file {p}: not readable YAML ({type(exc).__name__})"
            ) from None
        return cls.from_dict(data, where=f"markers file {p}")

    def write(self, path: str | os.PathLike[str]) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False), "utf-8")
