"""Template matcher: in-hand pose by cosine similarity of encoded sensor images (in-hand RGB+GelSight paper, §IV–VI).

The in-hand RGB+GelSight paper estimates the pose of an object held by a parallel
gripper from two palm cameras' binary masks and two fingertip GelSight depth
images.  Each image is encoded by a small convolutional autoencoder (a
*denoising* one for the masks, noisy mask in, clean mask out; a plain one for
the normalised tactile depth), and the pose is the template, rendered from the
CAD model over a grid of in-hand poses, whose features are most similar to the
observation's by cosine similarity — first on a coarse grid (5 mm / 5°), then
on a fine one (1 mm / 1°) re-sampled around the coarse best.

This module does the matching only; the templates are **given** to it as
arrays (:class:`TemplateBank`), rendered elsewhere (by the simulation layer,
or by whatever produced the robot's own templates):

* :class:`ConvAutoencoder` — the encoders (torch, CPU): two conv + max-pool
  stages to ``8 × H/4 × W/4`` features, mirrored by the decoder.  With the
  thesis's mask feature size (16 × 9 × 8 = 1152) from a 64 × 36 mask.
  :func:`fit_autoencoder` trains one, deterministically from a seed;
  :func:`load_encoders` reads the shipped pair.
* :class:`PcaEncoder` — the training-free fallback (principal components of the
  bank's own images), for tests and for a first look.
* :class:`TemplateMatcher` — per-sensor cosine similarity, combined as the
  **mean over the sensors used** (every sensor weighs the same, as the thesis
  compares its four feature vectors alike; a sensor left out of ``sensors`` is
  the thesis's Fig. 11 ablation), coarse ranking with non-maximum suppression
  in parameter space, then a coordinate-wise fine search through a caller's
  ``refine`` renderer, returning the top-k :class:`~manipgraph.frontends.matcher.PoseHypothesis`
  — the same type as the FPFH matcher's, so both front-ends feed a factor graph
  the same way.

Observations are records: :class:`~manipgraph.records.SilhouetteMask` for a
camera (``None`` for a camera that sees nothing: the all-background image) and
:class:`~manipgraph.records.TactileDepthImage` for a pad (depth normalised by
its ``max_depth``, as the thesis normalises "against the maximum sensing
depth").  A wrong image size or an unknown sensor is a
:class:`~manipgraph.errors.MeasurementError` naming the sensor.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError, ModelError
from manipgraph.frontends.icp import PoseMeasurement
from manipgraph.frontends.matcher import PoseHypothesis
from manipgraph.objects.symmetry import Symmetry
from manipgraph.records import SilhouetteMask, TactileDepthImage

Kind = Literal["mask", "depth"]
#: The shipped encoder weights (package data), reproducible with ``manipgraph train-matcher``.
WEIGHTS = "template_encoders.pt"


@dataclass(frozen=True)
class TemplateBank:
    """Templates: ``params`` (N, P) grid coordinates, ``G_T_O`` (N, 4, 4) the in-hand pose of each, and
    ``images[sensor]`` (N, H, W) float32 in [0, 1] (masks 0/1, tactile depth / max_depth).

    ``kinds[sensor]`` is ``"mask"`` or ``"depth"``; ``periods`` (P,) is each
    parameter's period (0: not periodic), used for distances in parameter space.
    """

    params: np.ndarray
    G_T_O: np.ndarray
    images: Mapping[str, np.ndarray]
    kinds: Mapping[str, Kind]
    periods: np.ndarray

    def __post_init__(self):
        p = np.asarray(self.params, dtype=float)
        if p.ndim != 2 or p.shape[0] == 0 or not np.all(np.isfinite(p)):
            raise MeasurementError(f"bank params: expected a finite (N, P) array with N ≥ 1, got shape {p.shape}")
        T = np.asarray(self.G_T_O, dtype=float)
        if T.shape != (p.shape[0], 4, 4):
            raise MeasurementError(f"bank G_T_O: expected shape ({p.shape[0]}, 4, 4), got {T.shape}")
        if set(self.images) != set(self.kinds) or not self.images:
            raise MeasurementError(f"bank: images {sorted(self.images)} and kinds {sorted(self.kinds)} must name "
                                   "the same non-empty set of sensors")
        for name, img in self.images.items():
            if img.ndim != 3 or img.shape[0] != p.shape[0]:
                raise MeasurementError(f"bank images[{name!r}]: expected ({p.shape[0]}, H, W), got {img.shape}")
            if self.kinds[name] not in ("mask", "depth"):
                raise MeasurementError(f"bank kinds[{name!r}]: must be 'mask' or 'depth', got {self.kinds[name]!r}")
        periods = np.asarray(self.periods, dtype=float)
        if periods.shape != (p.shape[1],):
            raise MeasurementError(f"bank periods: expected shape ({p.shape[1]},), got {periods.shape}")
        object.__setattr__(self, "params", p)
        object.__setattr__(self, "G_T_O", T)
        object.__setattr__(self, "periods", periods)

    def __len__(self) -> int:
        return self.params.shape[0]

    def shape(self, sensor: str) -> tuple[int, int]:
        return tuple(self.images[sensor].shape[1:])


class Encoder(Protocol):
    def encode(self, images: np.ndarray) -> np.ndarray:
        """(N, H, W) images → (N, F) features."""


def _autoencoder_module(channels: int = 8):
    import torch
    from torch import nn

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            self.encoder = nn.Sequential(
                nn.Conv2d(1, 16, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2),
                nn.Conv2d(16, channels, 3, padding=1), nn.ReLU(), nn.MaxPool2d(2))
            self.decoder = nn.Sequential(
                nn.Upsample(scale_factor=2), nn.Conv2d(channels, 16, 3, padding=1), nn.ReLU(),
                nn.Upsample(scale_factor=2), nn.Conv2d(16, 1, 3, padding=1))

        def forward(self, x: torch.Tensor) -> torch.Tensor:
            return self.decoder(self.encoder(x))

    return Net()


class ConvAutoencoder:
    """A convolutional autoencoder for (H, W) images with H, W divisible by 4; features ``8·H/4·W/4``."""

    def __init__(self, shape: tuple[int, int], state: Mapping | None = None):
        H, W = (int(s) for s in shape)
        if H % 4 or W % 4 or H < 4 or W < 4:
            raise ConfigError(f"ConvAutoencoder: image shape must be divisible by 4, got {shape}")
        self.shape = (H, W)
        self.net = _autoencoder_module()
        if state is not None:
            self.net.load_state_dict(state)
        self.net.eval()

    def _tensor(self, images: np.ndarray):
        import torch

        x = np.asarray(images, dtype=np.float32)
        if x.ndim != 3 or x.shape[1:] != self.shape:
            raise MeasurementError(f"encoder input: expected (N, {self.shape[0]}, {self.shape[1]}) images, "
                                   f"got {x.shape}")
        return torch.from_numpy(np.ascontiguousarray(x))[:, None]

    def encode(self, images: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad(), _single_thread():
            return self.net.encoder(self._tensor(images)).flatten(1).numpy().astype(float)

    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        """Decoded images (N, H, W) (the autoencoder's output, unclipped)."""
        import torch

        with torch.no_grad(), _single_thread():
            return self.net(self._tensor(images))[:, 0].numpy()


@contextmanager
def _single_thread(deterministic: bool | None = None):
    """Torch on one thread (and, with ``deterministic``, deterministic kernels) inside the block, restored after.

    The images are small (64 × 36): intra-op threads do not pay for them, and
    on a busy CPU they spin against other processes, an order of magnitude
    slower per image than one thread.
    """
    import torch

    threads, was = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(1)
    if deterministic is not None:
        torch.use_deterministic_algorithms(deterministic)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(was)


def fit_autoencoder(inputs: np.ndarray, targets: np.ndarray, *, seed: int, epochs: int = 8, batch: int = 64,
                    lr: float = 3e-3, progress: Callable[[int, float], None] | None = None) -> ConvAutoencoder:
    """Train a :class:`ConvAutoencoder` to map ``inputs`` to ``targets`` (both (N, H, W)), deterministically.

    Mean-squared error, Adam; the weights and the batch order come from ``seed``
    alone and the run is single-threaded with deterministic kernels, so the same
    data and seed give the same weights bit for bit.  ``progress(epoch, loss)``
    is called after each epoch.  A denoising autoencoder is this with noisy
    ``inputs`` and clean ``targets`` (the thesis's camera encoder).
    """
    import torch

    x, y = np.asarray(inputs, dtype=np.float32), np.asarray(targets, dtype=np.float32)
    if x.shape != y.shape or x.ndim != 3 or x.shape[0] == 0:
        raise MeasurementError(f"fit_autoencoder: inputs {x.shape} and targets {y.shape} must be equal (N, H, W)")
    with _single_thread(deterministic=True):
        torch.manual_seed(seed)
        model = ConvAutoencoder(x.shape[1:])
        net = model.net
        net.train()
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        X, Y = torch.from_numpy(x)[:, None], torch.from_numpy(y)[:, None]
        order_rng = np.random.default_rng(seed)
        for epoch in range(epochs):
            order = torch.from_numpy(order_rng.permutation(len(X)))
            total = 0.0
            for start in range(0, len(X), batch):
                idx = order[start:start + batch]
                opt.zero_grad()
                loss = torch.mean((net(X[idx]) - Y[idx]) ** 2)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            if progress is not None:
                progress(epoch, total / len(X))
        net.eval()
        return model


def save_encoders(encoders: Mapping[str, ConvAutoencoder], path: str | Path, meta: Mapping | None = None) -> Path:
    """Write ``{kind: encoder}`` (kinds ``mask``, ``depth``) with their shapes and ``meta`` to ``path``."""
    import torch

    torch.save({"encoders": {k: {"shape": e.shape, "state": e.net.state_dict()} for k, e in encoders.items()},
                "meta": dict(meta or {})}, Path(path))
    return Path(path)


def load_encoders(path: str | Path | None = None) -> dict[str, ConvAutoencoder]:
    """``{kind: ConvAutoencoder}`` from ``path`` (default: the shipped weights)."""
    import torch

    source = Path(path) if path is not None else Path(str(resources.files("manipgraph.frontends") / WEIGHTS))
    if not source.is_file():
        raise ModelError(f"encoder weights {source} not found; train them with `manipgraph train-matcher`")
    data = torch.load(source, map_location="cpu", weights_only=True)
    return {k: ConvAutoencoder(tuple(v["shape"]), v["state"]) for k, v in data["encoders"].items()}


class PcaEncoder:
    """Principal components of a set of images (no training): features are the first ``n`` coefficients."""

    def __init__(self, images: np.ndarray, n_components: int = 32):
        x = np.asarray(images, dtype=float).reshape(len(images), -1)
        self.shape = tuple(images.shape[1:])
        self.mean = x.mean(axis=0)
        _, _, Vt = np.linalg.svd(x - self.mean, full_matrices=False)
        self.components = Vt[:n_components]

    def encode(self, images: np.ndarray) -> np.ndarray:
        x = np.asarray(images, dtype=float)
        if x.ndim != 3 or x.shape[1:] != self.shape:
            raise MeasurementError(f"encoder input: expected (N, {self.shape[0]}, {self.shape[1]}) images, "
                                   f"got {x.shape}")
        return (x.reshape(len(x), -1) - self.mean) @ self.components.T


def pca_encoders(bank: TemplateBank, n_components: int = 32) -> dict[str, PcaEncoder]:
    """One :class:`PcaEncoder` per sensor of ``bank``, fitted on the bank's own images."""
    return {name: PcaEncoder(img, n_components) for name, img in bank.images.items()}


def _unit_rows(f: np.ndarray) -> np.ndarray:
    return f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)


Observation = Mapping[str, SilhouetteMask | TactileDepthImage | None]
Renderer = Callable[[np.ndarray], "TemplateBank | None"]


class TemplateMatcher:
    """Cosine-similarity template matching over a :class:`TemplateBank` with per-sensor encoders.

    ``encoders`` maps each sensor of the bank to its encoder (or each kind,
    ``"mask"`` / ``"depth"``, to one shared by the sensors of that kind);
    ``sensors`` picks the ones compared (default: all of the bank's).
    """

    def __init__(self, bank: TemplateBank, encoders: Mapping[str, Encoder], symmetry: Symmetry, *,
                 sensors: Sequence[str] | None = None):
        self.sensors = tuple(bank.images) if sensors is None else tuple(sensors)
        unknown = [s for s in self.sensors if s not in bank.images]
        if unknown or not self.sensors:
            raise ConfigError(f"sensors: {unknown or 'none given'} not in the bank's sensors {sorted(bank.images)}")
        self.bank = bank
        self.symmetry = symmetry
        self.encoders = {s: encoders[s] if s in encoders else encoders[bank.kinds[s]] for s in self.sensors}
        self.features = self._encode(bank)

    def _encode(self, bank: TemplateBank) -> dict[str, np.ndarray]:
        return {s: _unit_rows(self.encoders[s].encode(bank.images[s])) for s in self.sensors}

    def images(self, observation: Observation) -> dict[str, np.ndarray]:
        """The observation as the bank's images (1, H, W), validated: sensor names, sizes, record types."""
        out = {}
        for s in self.sensors:
            if s not in observation:
                raise MeasurementError(f"observation: sensor {s!r} missing (expected {list(self.sensors)}; "
                                       "pass None for a camera that sees nothing)")
            rec, kind, shape = observation[s], self.bank.kinds[s], self.bank.shape(s)
            if rec is None:
                if kind != "mask":
                    raise MeasurementError(f"observation[{s!r}]: a tactile pad needs its depth image (an image of "
                                           "zeros when it touches nothing), got None")
                img = np.zeros(shape)
            elif kind == "mask":
                if not isinstance(rec, SilhouetteMask):
                    raise MeasurementError(f"observation[{s!r}]: expected a SilhouetteMask, got {type(rec).__name__}")
                img = rec.mask.astype(float)
            else:
                if not isinstance(rec, TactileDepthImage):
                    raise MeasurementError(f"observation[{s!r}]: expected a TactileDepthImage, "
                                           f"got {type(rec).__name__}")
                img = np.clip(rec.depth / rec.max_depth, 0.0, 1.0)
            if img.shape != shape:
                raise MeasurementError(f"observation[{s!r}]: image of shape {img.shape}, the templates are {shape}; "
                                       "resample the image to the template size first")
            out[s] = img[None]
        return out

    def scores(self, observation: Observation, bank: TemplateBank | None = None) -> np.ndarray:
        """(N,) mean cosine similarity over the sensors used, of the observation against every template."""
        imgs = self.images(observation)
        feats = self.features if bank is None else self._encode(bank)
        total = np.zeros(len(self.bank if bank is None else bank))
        for s in self.sensors:
            total += feats[s] @ _unit_rows(self.encoders[s].encode(imgs[s]))[0]
        return total / len(self.sensors)

    def match(self, observation: Observation, *, k: int = 1, refine: Renderer | None = None,
              fine_steps: Sequence[float] | None = None, fine_window: int = 4, passes: int = 1,
              separation: Sequence[float] | None = None) -> list[PoseHypothesis]:
        """The top-``k`` hypotheses, best first.

        Coarse: every template scored; the best ``k`` that are at least
        ``separation`` (per parameter; default twice the bank's grid step) apart
        from each better one.  Fine (when ``refine`` is given): each survivor
        is improved by a coordinate search — along one parameter at a time, the
        ``2·fine_window + 1`` candidates ``fine_steps[j]`` apart are rendered by
        ``refine(params) -> TemplateBank | None`` (None: no candidate fits) and the best kept — ``passes``
        times over all parameters.  Parameter 0 is an angle (rad), the others
        lengths (m).  Each hypothesis's covariance is that of a uniform error
        over its last grid cell (step²/12: the angular step for the rotation
        block, the largest length step for the translation block), a statement
        of the grid's resolution rather than of the match's accuracy.
        """
        if k < 1 or fine_window < 0 or passes < 0:
            raise ConfigError(f"k ({k}) must be ≥ 1, fine_window ({fine_window}) and passes ({passes}) ≥ 0")
        scores = self.scores(observation)
        steps = _grid_steps(self.bank.params)
        sep = 2.0 * steps if separation is None else np.asarray(separation, dtype=float)
        seeds: list[int] = []
        for i in np.argsort(-scores, kind="stable"):
            if all(np.any(self._distance(self.bank.params[i], self.bank.params[j]) >= sep) for j in seeds):
                seeds.append(int(i))
            if len(seeds) == k:
                break
        results = [(self.bank.params[i], self.bank.G_T_O[i], float(scores[i])) for i in seeds]
        if refine is not None:
            fine = steps if fine_steps is None else np.asarray(fine_steps, dtype=float)
            if fine.shape != steps.shape:
                raise ConfigError(f"fine_steps: expected {steps.shape[0]} values (one per parameter), got {fine}")
            results = [self._refine(observation, p, T, s, refine, fine, fine_window, passes) for p, T, s in results]
            steps = fine
        results.sort(key=lambda r: -r[2])
        return [self._hypothesis(T, s, steps) for _, T, s in results]

    def _distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = np.abs(a - b)
        per = self.bank.periods
        return np.where(per > 0, np.minimum(d, np.where(per > 0, per, 1.0) - d), d)

    def _refine(self, observation, params, G_T_O, score, refine, fine, window, passes):
        offsets = np.arange(-window, window + 1, dtype=float)
        best = (np.array(params, dtype=float), G_T_O, score)
        for _ in range(passes):
            for j in range(len(fine)):
                if fine[j] <= 0:
                    continue
                cand = np.repeat(best[0][None], len(offsets), axis=0)
                cand[:, j] += offsets * fine[j]
                bank = refine(cand)
                if bank is None:  # no candidate fits the hand
                    continue
                s = self.scores(observation, bank)
                i = int(np.argmax(s))
                if s[i] > best[2]:
                    best = (bank.params[i], bank.G_T_O[i], float(s[i]))
        return best

    def _hypothesis(self, G_T_O: np.ndarray, score: float, steps: np.ndarray) -> PoseHypothesis:
        T = se3.from_matrix(G_T_O)
        cell = np.repeat([steps[0], np.max(steps[1:], initial=0.0)], 3)
        cov = np.diag(np.maximum(_RESOLUTION_FLOOR, cell) ** 2 / 12.0)
        info = np.linalg.inv(cov)
        measurement = PoseMeasurement(M_T_O=T, covariance=cov, information=(info + info.T) / 2, fitness=score,
                                      inlier_rmse=0.0, n_inliers=len(self.sensors), eigenvalue_ratio=1.0,
                                      unobserved=np.zeros((0, 6)))
        return PoseHypothesis(measurement=measurement, score=score, support=1, symmetry=self.symmetry)


# Smallest grid cell a hypothesis covariance assumes (rad ×3, m ×3): a parameter held fixed has step 0.
_RESOLUTION_FLOOR = np.array([1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4])


def _grid_steps(params: np.ndarray) -> np.ndarray:
    """Per parameter, the smallest non-zero spacing of its distinct values (0 when it takes one value)."""
    steps = []
    for col in params.T:
        values = np.unique(np.round(col, 9))
        steps.append(float(np.min(np.diff(values))) if len(values) > 1 else 0.0)
    return np.asarray(steps)


def downsample(mask: SilhouetteMask, factor: int) -> SilhouetteMask | None:
    """A mask block-averaged by ``factor`` (a pixel is set when at least half its block is), intrinsics scaled —
    a camera's full-resolution mask brought to the template resolution; ``None`` when no block stays set."""
    if not isinstance(factor, (int, np.integer)) or factor < 1:
        raise MeasurementError(f"factor must be an int ≥ 1, got {factor!r}")
    H, W = mask.mask.shape
    if H % factor or W % factor:
        raise MeasurementError(f"mask of shape {(H, W)} is not divisible by factor {factor}")
    blocks = mask.mask.reshape(H // factor, factor, W // factor, factor).mean(axis=(1, 3)) >= 0.5
    S = np.diag([1.0 / factor, 1.0 / factor, 1.0])
    K = S @ mask.K
    K[0, 2] = (mask.K[0, 2] + 0.5) / factor - 0.5
    K[1, 2] = (mask.K[1, 2] + 0.5) / factor - 0.5
    if not blocks.any():
        return None
    return SilhouetteMask(mask=blocks, K=K, stamp=mask.stamp)
