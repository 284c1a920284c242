"""Type stubs of the coray package (python/coray/__init__.py holds the docstrings)."""

import os
from typing import Any, Callable, Iterable, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt

__version__: str

ArrayLike = npt.ArrayLike
PathLike = Union[str, os.PathLike]
Progress = Union[bool, None, Callable[[int, int], Any]]

class Scene:
    def __init__(
        self,
        meshes: Iterable[Tuple[ArrayLike, ArrayLike]],
        instances: Optional[Iterable[Tuple[int, ArrayLike]]] = None,
        lights: Optional[Iterable[Tuple[ArrayLike, ArrayLike]]] = None,
        accel: str = "bvh",
    ) -> None: ...
    @classmethod
    def load(cls, path: PathLike, accel: str = "bvh") -> "Scene": ...
    @classmethod
    def from_trimesh(cls, obj: Any, accel: str = "bvh") -> "Scene": ...
    def intersect(
        self,
        origins: ArrayLike,
        directions: Optional[ArrayLike] = None,
        tmin: ArrayLike = 0.0,
        tmax: ArrayLike = ...,
        *,
        threads: Optional[int] = None,
        normals: bool = True,
    ) -> dict[str, np.ndarray]: ...
    def occluded(
        self,
        origins: ArrayLike,
        directions: Optional[ArrayLike] = None,
        tmin: ArrayLike = 0.0,
        tmax: ArrayLike = ...,
        *,
        threads: Optional[int] = None,
    ) -> npt.NDArray[np.bool_]: ...
    def intersect_all(
        self,
        origins: ArrayLike,
        directions: Optional[ArrayLike] = None,
        tmin: ArrayLike = 0.0,
        tmax: ArrayLike = ...,
        *,
        max_hits: int = 256,
        threads: Optional[int] = None,
    ) -> dict[str, np.ndarray]: ...
    def count_hits(
        self,
        origins: ArrayLike,
        directions: Optional[ArrayLike] = None,
        tmin: ArrayLike = 0.0,
        tmax: ArrayLike = ...,
        *,
        max_hits: int = 256,
        threads: Optional[int] = None,
    ) -> npt.NDArray[np.int32]: ...
    @property
    def triangle_count(self) -> int: ...
    @property
    def instance_count(self) -> int: ...
    @property
    def mesh_count(self) -> int: ...
    @property
    def light_count(self) -> int: ...
    @property
    def accel(self) -> str: ...
    @property
    def packet_isa(self) -> str: ...
    @property
    def structure_bytes(self) -> int: ...
    @property
    def bounds(self) -> npt.NDArray[np.float32]: ...

def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 1.0, 0.0)) -> npt.NDArray[np.float64]: ...
def render(
    scene: Scene,
    view: Optional[PathLike] = None,
    *,
    eye: Optional[ArrayLike] = None,
    target: Optional[ArrayLike] = None,
    up: ArrayLike = (0.0, 1.0, 0.0),
    fov: Optional[float] = None,
    width: Optional[int] = None,
    height: Optional[int] = None,
    spp: Optional[int] = None,
    near: Optional[float] = None,
    threads: Optional[int] = None,
    progress: Progress = True,
    region: Optional[Tuple[int, int, int, int]] = None,
) -> npt.NDArray[np.float32]: ...
def stats(
    scene: Scene,
    view: Optional[PathLike] = None,
    *,
    eye: Optional[ArrayLike] = None,
    target: Optional[ArrayLike] = None,
    up: ArrayLike = (0.0, 1.0, 0.0),
    fov: Optional[float] = None,
    width: Optional[int] = None,
    height: Optional[int] = None,
    spp: Optional[int] = None,
    near: Optional[float] = None,
    threads: Optional[int] = None,
    direct: bool = True,
    task_bytes: int = ...,
) -> dict[str, Any]: ...
