"""A move: the paper's action ``(i, j, k)`` plus the moved module's new orientation."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from maniskill_recon.model.errors import ReconError
from maniskill_recon.model.orientation import orientation_to_faces


@dataclass(frozen=True)
class Move:
    """Detach module ``module`` and dock it next to module ``onto`` across ``onto``'s local face ``face``.

    The world direction of the docking is ``onto``'s ``faces[face]``; the moved module takes the
    orientation ``faces``. ``faces`` is kept as given (strings) so that an invalid orientation in a
    plan file is reported as an illegal move, not lost in parsing.
    """

    module: int
    onto: int
    face: int
    faces: tuple[str, ...]

    @classmethod
    def make(cls, module: int, onto: int, face: int, orientation: int) -> Move:
        """Build a move from an orientation index."""
        return cls(int(module), int(onto), int(face), tuple(orientation_to_faces(orientation)))

    def to_dict(self) -> dict[str, Any]:
        return {"module": self.module, "onto": self.onto, "face": self.face, "faces": list(self.faces)}

    @classmethod
    def from_dict(cls, data: object, where: str = "move") -> Move:
        """Parse the JSON form; structural problems raise :class:`ReconError` (legality is checked later)."""
        if not isinstance(data, dict):
            raise ReconError(f"{where}: must be an object with module, onto, face, faces")
        for key in ("module", "onto", "face", "faces"):
            if key not in data:
                raise ReconError(f"{where}: missing field {key!r}")
        for key in ("module", "onto", "face"):
            value = data[key]
            if not isinstance(value, int) or isinstance(value, bool):
                raise ReconError(f"{where}: {key} must be an integer")
        faces = data["faces"]
        if not isinstance(faces, list) or not all(isinstance(f, str) for f in faces):
            raise ReconError(f"{where}: faces must be a list of direction strings")
        return cls(data["module"], data["onto"], data["face"], tuple(faces))
