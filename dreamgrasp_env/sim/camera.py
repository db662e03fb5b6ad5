"""Cameras as small dataclasses (ManiSkill-style), rendered with PyBullet's TinyRenderer (CPU, no display)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet

from dreamgrasp_env.utils.transforms import CV_TO_GL, invert, is_rigid, look_at_cv


def _is_int(x) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool | np.bool_)


def _is_real(x) -> bool:
    number = isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool | np.bool_)
    return number and bool(np.isfinite(x))


def _matrix(where: str, key: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """`value` as a finite float array of `shape`, or a ValueError naming the field."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != shape or not np.all(np.isfinite(a)):
        want = "x".join(map(str, shape)) if len(shape) > 1 else f"{shape[0]}-vector"
        raise ValueError(f"{where}: {key} must be a finite {want} of numbers, got {value!r}")
    return a


@dataclass(frozen=True)
class CameraConfig:
    """A pinhole camera: where it is (look-at or an explicit cam2world) and its intrinsics.

    `fov_deg` is the vertical field of view; give `K` (3x3) instead for arbitrary intrinsics.
    Poses are OpenCV convention (x right, y down, z forward), world frame.
    """

    name: str
    width: int = 256
    height: int = 256
    fov_deg: float = 60.0
    eye: tuple[float, float, float] = (0.0, 0.0, 1.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    cam2world_matrix: tuple[tuple[float, ...], ...] | None = None
    K: tuple[tuple[float, ...], ...] | None = None
    near: float = 0.05
    far: float = 4.0

    def __post_init__(self) -> None:
        """Every field checked at construction, so a bad camera fails here and not as NaN extrinsics later."""
        where = f"CameraConfig {self.name!r}"
        for key in ("width", "height"):
            value = getattr(self, key)
            if not _is_int(value) or value <= 0:
                raise ValueError(f"{where}: {key} must be a positive int, got {value!r}")
        for key in ("fov_deg", "near", "far"):
            if not _is_real(getattr(self, key)):
                raise ValueError(f"{where}: {key} must be a finite number, got {getattr(self, key)!r}")
        if not 1.0 < self.fov_deg < 179.0:
            raise ValueError(f"{where}: fov_deg must be in (1, 179), got {self.fov_deg}")
        if not 0.0 < self.near < self.far:
            raise ValueError(f"{where}: need 0 < near < far, got near {self.near}, far {self.far}")
        if self.K is not None:
            K = _matrix(where, "K", self.K, (3, 3))
            if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
                raise ValueError(f"{where}: K needs positive focal lengths and a last row 0 0 1, got {K.tolist()}")
        if self.cam2world_matrix is not None:
            if not is_rigid(_matrix(where, "cam2world_matrix", self.cam2world_matrix, (4, 4)), atol=1e-4):
                raise ValueError(f"{where}: cam2world_matrix is not rigid (rotation with det +1, last row 0 0 0 1)")
            return  # eye, target and up are not used
        eye, target, up = (_matrix(where, key, getattr(self, key), (3,)) for key in ("eye", "target", "up"))
        forward = target - eye
        if np.linalg.norm(forward) < 1e-9:
            raise ValueError(f"{where}: eye and target are the same point {eye.tolist()}; the camera looks nowhere")
        if np.linalg.norm(up) < 1e-9:
            raise ValueError(f"{where}: up is the zero vector")
        if np.linalg.norm(np.cross(forward / np.linalg.norm(forward), up / np.linalg.norm(up))) < 1e-6:
            raise ValueError(f"{where}: up {up.tolist()} is parallel to the viewing direction (target - eye)")

    def with_size(self, width: int, height: int) -> CameraConfig:
        """The same camera at another resolution (K scaled when given explicitly)."""
        K = None
        if self.K is not None:
            K = np.array(self.K, dtype=float)
            K[0] *= width / self.width
            K[1] *= height / self.height
            K = tuple(map(tuple, K))
        return CameraConfig(**{**self.__dict__, "width": width, "height": height, "K": K})

    @property
    def intrinsic_cv(self) -> np.ndarray:
        """3x3 K in pixels (principal point at the image centre unless K was given)."""
        if self.K is not None:
            return np.array(self.K, dtype=float)
        fy = 0.5 * self.height / np.tan(np.deg2rad(self.fov_deg) / 2.0)
        return np.array([[fy, 0.0, self.width / 2.0], [0.0, fy, self.height / 2.0], [0.0, 0.0, 1.0]])

    @property
    def cam2world(self) -> np.ndarray:
        if self.cam2world_matrix is not None:
            return np.array(self.cam2world_matrix, dtype=float)
        return look_at_cv(np.array(self.eye), np.array(self.target), np.array(self.up))

    @property
    def extrinsic_cv(self) -> np.ndarray:
        """world2cam (OpenCV), as ManiSkill names it."""
        return invert(self.cam2world)

    def gl_view_matrix(self) -> list[float]:
        """PyBullet view matrix: OpenGL world2cam, column-major flat."""
        return list((CV_TO_GL @ self.extrinsic_cv).T.reshape(-1))

    def gl_projection_matrix(self) -> list[float]:
        """PyBullet projection matrix built from K so rendering and K agree exactly."""
        K = self.intrinsic_cv
        w, h, n, f = self.width, self.height, self.near, self.far
        P = np.zeros((4, 4))
        P[0, 0] = 2.0 * K[0, 0] / w
        P[1, 1] = 2.0 * K[1, 1] / h
        P[0, 2] = 1.0 - 2.0 * K[0, 2] / w
        P[1, 2] = 2.0 * K[1, 2] / h - 1.0
        P[2, 2] = -(f + n) / (f - n)
        P[2, 3] = -2.0 * f * n / (f - n)
        P[3, 2] = -1.0
        return list(P.T.reshape(-1))


@dataclass
class CameraImages:
    """What one render returns: RGB uint8 [H,W,3], metric depth [H,W] (z in the camera frame), body ids [H,W]."""

    rgb: np.ndarray
    depth: np.ndarray
    body_ids: np.ndarray
    camera: CameraConfig = field(repr=False)


@dataclass(frozen=True)
class Lighting:
    """TinyRenderer's light: a direction towards the light, its colour and the shading coefficients.

    The default is the light every easy scene is rendered in (PyBullet's own coefficients); hard scenes
    draw one per seed (`random_lighting`).
    """

    direction: tuple[float, float, float] = (-0.3, -0.5, 1.0)
    color: tuple[float, float, float] | None = None
    ambient: float | None = None
    diffuse: float | None = None
    specular: float | None = None

    def camera_image_args(self) -> dict:
        """Keyword arguments of `getCameraImage` (the coefficients left at PyBullet's when None)."""
        args = {"lightDirection": list(self.direction)}
        for key, value in (
            ("lightColor", self.color),
            ("lightAmbientCoeff", self.ambient),
            ("lightDiffuseCoeff", self.diffuse),
            ("lightSpecularCoeff", self.specular),
        ):
            if value is not None:
                args[key] = list(value) if isinstance(value, tuple) else float(value)
        return args

    def as_dict(self) -> dict:
        return {
            "direction": list(self.direction),
            "color": None if self.color is None else list(self.color),
            "ambient": self.ambient,
            "diffuse": self.diffuse,
            "specular": self.specular,
        }


DEFAULT_LIGHTING = Lighting()


def random_lighting(rng: np.random.Generator) -> Lighting:
    """A light from anywhere above the front half, warm to cool, dim to bright ambient."""
    azimuth, elevation = rng.uniform(-np.pi, np.pi), rng.uniform(np.deg2rad(20), np.deg2rad(80))
    direction = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation))
    warmth = rng.uniform(-1, 1)
    color = (
        (1.0, 1.0 - 0.08 * abs(warmth), 1.0 - 0.2 * max(warmth, 0.0))
        if warmth > 0
        else (1.0 - 0.15 * abs(warmth), 1.0 - 0.05 * abs(warmth), 1.0)
    )
    return Lighting(
        tuple(map(float, direction)),
        tuple(map(float, color)),
        float(rng.uniform(0.35, 0.75)),
        float(rng.uniform(0.25, 0.6)),
        float(rng.uniform(0.0, 0.15)),
    )


def render(client, camera: CameraConfig, shadow: bool = False, lighting: Lighting | None = None) -> CameraImages:
    """Render one camera with TinyRenderer; deterministic, needs no GPU or display."""
    w, h = camera.width, camera.height
    _, _, rgba, depth_buffer, seg = client.getCameraImage(
        w,
        h,
        viewMatrix=camera.gl_view_matrix(),
        projectionMatrix=camera.gl_projection_matrix(),
        renderer=pybullet.ER_TINY_RENDERER,
        shadow=int(shadow),
        **(lighting or DEFAULT_LIGHTING).camera_image_args(),
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)
    zbuf = np.asarray(depth_buffer, dtype=np.float64).reshape(h, w)
    n, f = camera.near, camera.far
    depth = (f * n / (f - (f - n) * zbuf)).astype(np.float32)
    seg = np.asarray(seg, dtype=np.int64).reshape(h, w)
    background = seg < 0
    depth[background] = 0.0
    body_ids = np.where(background, -1, seg).astype(np.int32)  # body unique id per pixel, -1 background
    return CameraImages(rgb=np.ascontiguousarray(rgba[..., :3]), depth=depth, body_ids=body_ids, camera=camera)
