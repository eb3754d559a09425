"""Open-vocabulary object and part queries on a feature-distilled scene, geometric object
proposals without any language model, PCA colouring, and ground truth for simulated scenes.

Query (paper §3.4, released code's working values): decode every Gaussian's latent with the
object head, take the cosine similarity to the positive text and the negatives ("object",
"things", plus the user's), softmax over them with a temperature, keep the Gaussians whose
positive probability exceeds τ, and drop spatial outliers with DBSCAN. A part query does the
same with the part head, restricted to the object's Gaussians. Nothing here mutates the
scene: everything runs under ``no_grad`` on read-only views of its tensors.

Speed: for the two-layer :class:`~splat.features.distill.FeatureDecoder` the cosines are
computed without materialising the C-dimensional features: with hidden ``h``, head
``W [C,H], b [C]`` and unit text ``t``, ``f·t = h·(Wᵀt) + b·t`` and
``|f|² = hᵀ(WᵀW)h + 2h·(Wᵀb) + |b|²``, so the cost is O(N·H²) instead of O(N·H·C).
"""

from __future__ import annotations

import base64
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.frame import Frame
from splat.features.distill import FeatureDecoder, head_gram, head_norm_sq
from splat.features.lift import visible_pixels
from splat.features.protocols import TextEncoder
from splat.scene import GaussianScene

DEFAULT_NEGATIVES = ("object", "things")

# Per feature backend: (object, part) floor on the cosine of each kept Gaussian to the text,
# used when QueryConfig leaves them None. sim-labels, measured with ``graspsplats bench
# query`` (floor section) on the seed-0 30-frame scan, 10 absent object words: those that
# still win the softmax somewhere reach a best cosine of at most 0.57 ("bottle"), while
# the clusters of the present objects sit at a median of 0.85-0.95; as a per-Gaussian
# filter 0.65 also drops weak look-alikes (robot, neighbours) before DBSCAN (seed-0 scene:
# mean object IoU 0.67 -> 0.82, the screwdriver otherwise loses to a robot cluster). Parts
# are blurrier (pan handle median 0.65), so their floor is lower, 0.5; it does not stop
# every absent part word ("wheel" on the screwdriver reaches 0.58).
# maskclip: not measured (no CLIP weights on our machines; CLIP image-text cosines sit
# near 0.2-0.3, so these values would reject everything): no floor (-1).
MIN_SIMILARITY: dict[str, tuple[float, float]] = {
    "sim": (0.65, 0.5),
    "maskclip": (-1.0, -1.0),
}


class QueryError(ValueError):
    """A query that cannot be run at all (bad text, scene without features, dim mismatch)."""


@dataclass(frozen=True)
class QueryConfig:
    """Configuration of object / part queries."""

    temperature: float = 0.1
    """Softmax temperature over [positive, negatives] (released code with CLIP: 0.05; MiniLM's
    unrelated nouns sit at cosine ~0.3-0.4, nearer "object" than CLIP's, so 0.1 separates
    better; measured in ``graspsplats bench query``)."""
    object_threshold: float = 0.6
    """τ for objects: keep Gaussians whose positive probability exceeds it (paper: 0.6)."""
    part_threshold: float = 0.6
    """τ for parts (paper: 0.6; released code 0.7)."""
    negatives: tuple[str, ...] = DEFAULT_NEGATIVES
    """Canonical negatives, always added before the user's (paper / released code)."""
    object_eps: float = 0.015
    """DBSCAN radius [m] for objects (released code: 0.015); raised to ``eps_spacing`` times
    the scene's median Gaussian spacing when that is larger (sparse CPU-sized scenes)."""
    object_min_samples: int = 10
    """DBSCAN core size for objects (released code: 10)."""
    part_eps: float = 0.02
    """DBSCAN radius [m] for parts (released code: 0.02), raised like ``object_eps``."""
    part_min_samples: int = 15
    """DBSCAN core size for parts (released code: 15); lowered to a third of the
    candidates when there are fewer, so a small part is not all noise."""
    eps_spacing: float = 2.5
    """Minimum DBSCAN radius in units of the median nearest-neighbour spacing."""
    keep: str = "similar"
    """Which DBSCAN clusters to keep: ``"similar"``, the one cluster with the most similarity
    above the floor (the sum over its Gaussians of ``cos - min_similarity``: one object to
    grasp); ``"largest"``, the cluster with the most Gaussians (the released code); ``"all"``,
    every cluster (all mugs), only noise dropped. "largest" lost the screwdriver to the
    robot's arm in two of 24 bench arrangements: 650 arm Gaussians decoded at cosine ~0.68
    (just over the floor), the screwdriver's 100 at ~0.99."""
    chunk: int = 131_072
    """Gaussians decoded per chunk (bounds memory on big scenes)."""
    min_similarity: float | None = None
    """Absolute floor: a Gaussian is kept only if the cosine of its decoded object feature
    to the positive text is at least this (before DBSCAN); when none is, the selection is
    empty with a reason. A word absent from the scene can still win the softmax against the
    negatives somewhere. None = the feature backend's measured default
    (:data:`MIN_SIMILARITY`)."""
    part_min_similarity: float | None = None
    """The same floor for part queries (part head); None = the backend's default."""

    def __post_init__(self) -> None:
        ok = (
            self.temperature > 0
            and 0 <= self.object_threshold < 1
            and 0 <= self.part_threshold < 1
            and self.object_eps > 0
            and self.part_eps > 0
            and self.object_min_samples >= 1
            and self.part_min_samples >= 1
            and self.keep in KEEP_MODES
            and self.chunk >= 1
            and all(
                m is None or -1 <= m <= 1 for m in (self.min_similarity, self.part_min_similarity)
            )
        )
        if not ok:
            raise ValueError(f"QueryConfig: invalid values {self}")


@dataclass(frozen=True, eq=False)
class Selection:
    """Gaussians chosen by a query: ``indices [M]`` into the scene and their ``scores [M]``.

    ``reason`` is None for a normal non-empty answer, else why it is empty (or a note).
    """

    indices: torch.Tensor  # [M] int64
    scores: torch.Tensor  # [M] float32 (positive probability; 1 for proposals)
    reason: str | None = None
    text: str = ""
    level: str = "object"  # "object" | "part" | "proposal"
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.indices.numel())

    @property
    def empty(self) -> bool:
        return len(self) == 0

    def mask(self, n: int) -> torch.Tensor:  # -> [n] bool
        m = torch.zeros(n, dtype=torch.bool)
        m[self.indices.cpu()] = True
        return m

    @staticmethod
    def nothing(reason: str, text: str = "", level: str = "object", **info: Any) -> Selection:
        return Selection(
            torch.zeros(0, dtype=torch.long), torch.zeros(0), reason, text, level, info=info
        )


# --- pure functions -------------------------------------------------------------------


def head_cosines(
    decoder: FeatureDecoder,
    latents: torch.Tensor,  # [N,D]
    texts: torch.Tensor,  # [T,C] unit rows
    head: str = "object",
    chunk: int = 131_072,
) -> torch.Tensor:  # -> [N,T]
    """Cosine similarity of each Gaussian's decoded feature to each text (module docstring)."""
    lin = decoder.head(head)
    W, b = lin.weight, lin.bias  # [C,H], [C]
    texts = texts.to(W)
    Wt = W.T @ texts.T  # [H,T]
    bt = b @ texts.T  # [T]
    G = W.T @ W  # [H,H]
    Wb = W.T @ b  # [H]
    bb = b @ b
    out = []
    for s in range(0, latents.shape[0], chunk):
        h = decoder.hidden(latents[s : s + chunk].to(W))  # [n,H]
        dots = h @ Wt + bt  # [n,T]
        sq = ((h @ G) * h).sum(-1) + 2 * (h @ Wb) + bb  # [n]
        out.append(dots / sq.clamp(min=1e-12).sqrt()[:, None])
    if not out:
        return torch.zeros(0, texts.shape[0])
    return torch.cat(out)


def relevancy(cos: torch.Tensor, temperature: float) -> torch.Tensor:  # [N,T] -> [N]
    """Softmax probability of column 0 (the positive) over [positive, negatives...]."""
    return torch.softmax(cos / temperature, dim=-1)[:, 0]


def median_spacing(points: np.ndarray) -> float:  # points [N,3]
    """Median distance from a point to its nearest neighbour (0 for fewer than 2 points)."""
    if len(points) < 2:
        return 0.0
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=2)
    return float(np.median(d[:, 1]))


KEEP_MODES = ("similar", "largest", "all")


def dbscan_keep(
    points: np.ndarray,  # [M,3]
    eps: float,
    min_samples: int,
    keep: str = "largest",
    weights: np.ndarray | None = None,  # [M] >= 0, for keep="similar"
) -> np.ndarray:  # -> [M] bool
    """Points that DBSCAN puts in a cluster (``"all"``), in the largest one (``"largest"``)
    or in the one with the largest sum of ``weights`` (``"similar"``; ties: the larger)."""
    if keep not in KEEP_MODES:
        raise ValueError(f"dbscan_keep: keep must be one of {KEEP_MODES}, got {keep!r}")
    if keep == "similar" and (weights is None or len(weights) != len(points)):
        raise ValueError(
            f"dbscan_keep: keep='similar' needs one weight per point ({len(points)}), got "
            f"{None if weights is None else len(weights)}"
        )
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    from sklearn.cluster import DBSCAN

    labels = DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)
    if keep == "all":
        return labels >= 0
    good = labels >= 0
    if not good.any():
        return np.zeros(len(points), dtype=bool)
    size = np.bincount(labels[good]).astype(np.float64)
    if keep == "largest":
        return labels == size.argmax()
    mass = np.bincount(labels[good], weights=np.asarray(weights, np.float64)[good])
    best = np.lexsort((size, mass))[-1]  # the most similarity; ties go to the larger
    return labels == best


# --- scenes and their text encoders -----------------------------------------------------


def scene_text_encoder(scene: GaussianScene) -> TextEncoder:
    """The text encoder matching the features the scene was distilled from."""
    meta = scene.metadata.get("features")
    if not meta:
        raise QueryError(
            "this scene was built without features (--features none), so it cannot be "
            "queried by text; rebuild with --features sim (simulated data) or --features "
            "maskclip, or pick an object from the geometric proposals"
        )
    from splat.features import text_encoder_from_metadata

    return text_encoder_from_metadata(meta)


def check_decoder(scene: GaussianScene, encoder: TextEncoder | None = None) -> FeatureDecoder:
    """The scene's decoder, or QueryError saying why it cannot decode."""
    dec = scene.decoder
    if dec is None or scene.latent_dim == 0:
        raise QueryError(
            "this scene has no feature decoder (built with --features none?); rebuild with "
            "--features sim|maskclip, or use the geometric proposals"
        )
    if not isinstance(dec, FeatureDecoder):
        raise QueryError(f"scene decoder is a {type(dec).__name__}, expected FeatureDecoder")
    if dec.latent_dim != scene.latent_dim:
        raise QueryError(
            f"decoder/latent dimension mismatch: the decoder takes {dec.latent_dim}-d latents "
            f"but the scene's Gaussians have {scene.latent_dim}-d; the scene files are from "
            "different builds: rebuild the scene"
        )
    if encoder is not None and dec.out_dim != encoder.dim:
        raise QueryError(
            f"decoder/text dimension mismatch: the decoder outputs {dec.out_dim}-d features but "
            f"the text encoder {encoder.name} gives {encoder.dim}-d vectors"
        )
    return dec


def similarity_floors(scene: GaussianScene, config: QueryConfig) -> dict[str, float]:
    """{"object": floor, "part": floor}: the config's, else the scene's feature backend's
    default (:data:`MIN_SIMILARITY`; -1 = no floor for an unknown backend)."""
    backend = (scene.metadata.get("features") or {}).get("backend", "sim")
    obj, part = MIN_SIMILARITY.get(backend, (-1.0, -1.0))
    return {
        "object": obj if config.min_similarity is None else config.min_similarity,
        "part": part if config.part_min_similarity is None else config.part_min_similarity,
    }


def _clean_text(text: str, what: str) -> str:
    t = " ".join(str(text).split())
    if not t:
        raise QueryError(f"empty {what} text: type a word such as 'mug' (object) or 'handle'")
    return t


class SceneQuery:
    """Queries on one scene. Caches text encodings and the Gaussians' spacing; the scene is
    only read (its tensors may be moved by a tracker between queries)."""

    def __init__(
        self,
        scene: GaussianScene,
        encoder: TextEncoder | None = None,
        config: QueryConfig = QueryConfig(),
    ) -> None:
        self.scene = scene
        self.encoder = encoder if encoder is not None else scene_text_encoder(scene)
        self.decoder = check_decoder(scene, self.encoder)
        self.config = config
        self.floors = similarity_floors(scene, config)
        self._texts: dict[tuple[str, ...], torch.Tensor] = {}
        self._spacing: float | None = None
        self._heads: dict[str, tuple[Any, torch.Tensor, torch.Tensor]] = {}

    def warm_up(self) -> None:
        """Load the text model and decode the per-Gaussian features now, so that the first
        query costs what every later one does (the engine calls this after build / load)."""
        self.texts("object", ())
        for head in ("object", "part"):
            self._decoded(head)
        self.spacing()
        self.object("object")  # the selection path once, result unused
        # That query may stop before its DBSCAN (no Gaussian resembles "object" enough), and
        # the first DBSCAN imports scikit-learn: about 0.7 s, seen on the operator's first query.
        dbscan_keep(np.zeros((4, 3)), 0.01, 2)

    def texts(self, positive: str, negatives: Sequence[str]) -> torch.Tensor:  # -> [T,C]
        key = (positive, *self.config.negatives, *negatives)
        if key not in self._texts:
            enc = self.encoder.encode(list(key)).float()
            self._texts[key] = F.normalize(enc, dim=-1)
        return self._texts[key]

    @torch.no_grad()
    def _decoded(self, head: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-Gaussian text-independent part of :func:`head_cosines`: ``h/|f|`` [N,H] and
        ``1/|f|`` [N], so a query costs one [N,H]x[H,T] product. Recomputed when the
        latents or the decoder change (checked by tensor identity and version counters)."""
        lat = self.scene.latents
        key = (
            id(lat),
            lat._version,
            id(self.decoder),
            tuple(p._version for p in self.decoder.parameters()),
        )
        hit = self._heads.get(head)
        if hit is not None and hit[0] == key:
            return hit[1], hit[2]
        lin = self.decoder.head(head)
        W = lin.weight
        gram = head_gram(lin)
        hs, inv = [], []
        for s in range(0, lat.shape[0], self.config.chunk):
            h = self.decoder.hidden(lat.detach()[s : s + self.config.chunk].to(W))
            r = head_norm_sq(h, gram).clamp(min=1e-12).rsqrt()
            hs.append(h * r[:, None])
            inv.append(r)
        empty = torch.zeros(0, W.shape[1]), torch.zeros(0)
        out = (torch.cat(hs), torch.cat(inv)) if hs else empty
        self._heads[head] = (key, *out)
        return out

    def spacing(self) -> float:
        if self._spacing is None:
            self._spacing = median_spacing(self.scene.means.detach().cpu().numpy())
        return self._spacing

    @torch.no_grad()
    def _select(
        self,
        text: str,
        negatives: Sequence[str],
        head: str,
        candidates: torch.Tensor | None,  # [M] int64 or None = all
        threshold: float,
        eps: float,
        min_samples: int,
    ) -> Selection:
        t0 = time.perf_counter()
        level = head
        text = _clean_text(text, head)
        negatives = [n for n in (" ".join(str(x).split()) for x in negatives) if n]
        cfg = self.config
        idx = (
            torch.arange(len(self.scene), device=self.scene.device)
            if candidates is None
            else candidates.to(self.scene.device)
        )
        if len(idx) == 0:
            return Selection.nothing(f"no {head} candidates to search for {text!r}", text, level)
        T = self.texts(text, negatives)
        hs, inv = self._decoded(head)
        lin = self.decoder.head(head)
        Wt, bt = lin.weight.T @ T.T.to(lin.weight), lin.bias @ T.T.to(lin.weight)  # [H,T], [T]
        if candidates is not None:  # no gather copy for a whole-scene query
            hs, inv = hs[idx], inv[idx]
        cos = hs @ Wt + inv[:, None] * bt  # = head_cosines(...)[idx], see _decoded
        p = relevancy(cos, cfg.temperature)
        # The softmax only ranks the text against the negatives: a word absent from the
        # scene still wins somewhere, and weakly similar Gaussians elsewhere (the robot,
        # a neighbour) can outnumber the object in DBSCAN. Each kept Gaussian must also
        # resemble the text in absolute terms.
        floor = self.floors[head]
        similar = cos[:, 0] >= floor
        keep = (p > threshold) & similar
        best = float(p.max()) if len(p) else 0.0
        best_cos = float(cos[:, 0].max()) if len(p) else -1.0
        if not bool(keep.any()) and (not bool(similar.any()) or bool((p > threshold).any())):
            return Selection.nothing(
                f"nothing in the scene resembles {text!r}: no Gaussian that beats the "
                f"negatives has a {head} cosine to it at the floor {floor:.2f} "
                f"(QueryConfig.min_similarity; best cosine {best_cos:.2f}), so the word is "
                "probably not in the scene",
                text,
                level,
                best_score=best,
                similarity=best_cos,
                seconds=time.perf_counter() - t0,
            )
        if not bool(keep.any()):
            return Selection.nothing(
                f"no Gaussian matches {text!r}: best {head} score {best:.2f} <= τ={threshold} "
                "(against the negatives); try another word, fewer negatives or a lower "
                "threshold",
                text,
                level,
                best_score=best,
                seconds=time.perf_counter() - t0,
            )
        sel, score = idx[keep], p[keep]
        pts = self.scene.means.detach()[sel].cpu().numpy()
        eps = max(eps, cfg.eps_spacing * self.spacing())
        ms = max(1, min(min_samples, len(sel) // 3))
        # How far above the floor each kept Gaussian is: the "similar" cluster's weight.
        margin = (cos[:, 0][keep] - floor).clamp(min=0).cpu().numpy()
        ok = torch.from_numpy(dbscan_keep(pts, eps, ms, cfg.keep, margin)).to(sel.device)
        if not bool(ok.any()) and ms > 3:
            # A thin part (a handle: about one Gaussian across at ~1 cm spacing) has few
            # neighbours within eps even where it is solid; density fitted to surfaces
            # would drop it whole, so try once more at a third of the density.
            ms = max(3, ms // 3)
            ok = torch.from_numpy(dbscan_keep(pts, eps, ms, cfg.keep, margin)).to(sel.device)
        if not bool(ok.any()):
            return Selection.nothing(
                f"{int(keep.sum())} Gaussian(s) scored above τ={threshold} for {text!r} but "
                f"DBSCAN (eps {eps * 100:.1f} cm, {ms} samples) found no cluster among them",
                text,
                level,
                best_score=best,
            )
        return Selection(
            indices=sel[ok].cpu(),
            scores=score[ok].float().cpu(),
            reason=None,
            text=text,
            level=level,
            seconds=time.perf_counter() - t0,
            info={
                "candidates": len(idx),
                "above_threshold": int(keep.sum()),
                "eps_m": eps,
                "min_samples": ms,
                "best_score": best,
                "similarity": float(cos[:, 0][keep][ok.to(keep.device)].median()),
                "best_similarity": best_cos,
                "min_similarity": floor,
            },
        )

    def object(self, text: str, negatives: Sequence[str] = ()) -> Selection:
        """The Gaussians of the object ``text`` (empty Selection with a reason if none)."""
        c = self.config
        return self._select(
            text,
            negatives,
            "object",
            None,
            c.object_threshold,
            c.object_eps,
            c.object_min_samples,
        )

    def part(self, text: str, within: Selection, negatives: Sequence[str] = ()) -> Selection:
        """The Gaussians of part ``text`` among ``within``'s (the object's) Gaussians."""
        c = self.config
        if within.empty:
            text = _clean_text(text, "part")
            return Selection.nothing(
                f"no part {text!r}: the object selection is empty ({within.reason})", text, "part"
            )
        return self._select(
            text,
            negatives,
            "part",
            within.indices,
            c.part_threshold,
            c.part_eps,
            c.part_min_samples,
        )


# --- decoded features and PCA colouring -----------------------------------------------


@torch.no_grad()
def decode_features(
    scene: GaussianScene, head: str = "object", chunk: int = 65_536
) -> torch.Tensor:  # -> [N,C] unit rows
    """Every Gaussian's decoded feature (normalised), chunked."""
    dec = check_decoder(scene)
    lin = dec.head(head)
    out = [
        F.normalize(lin(dec.hidden(scene.latents.detach()[s : s + chunk])), dim=-1)
        for s in range(0, len(scene), chunk)
    ]
    return torch.cat(out) if out else torch.zeros(0, dec.out_dim)


def pca_colors(features: torch.Tensor, max_fit: int = 20_000, seed: int = 0) -> torch.Tensor:
    """3-channel PCA colouring [N,3] in [0,1] of features [N,C]: the top three principal
    components (fitted on at most ``max_fit`` rows), each mapped from its 1st-99th
    percentile range to [0, 1] so a few outliers do not wash the colours out."""
    x = features.detach().float()
    n = x.shape[0]
    if n == 0:
        return torch.zeros(0, 3)
    gen = torch.Generator().manual_seed(seed)
    fit = x[torch.randperm(n, generator=gen)[:max_fit]] if n > max_fit else x
    mu = fit.mean(0)
    _, _, V = torch.linalg.svd(fit - mu, full_matrices=False)  # V [k,C]
    comps = V[:3]
    if comps.shape[0] < 3:
        comps = torch.cat([comps, torch.zeros(3 - comps.shape[0], x.shape[1])])
    y = (x - mu) @ comps.T  # [N,3]
    lo = torch.quantile(y[:max_fit], 0.01, dim=0)
    hi = torch.quantile(y[:max_fit], 0.99, dim=0)
    return ((y - lo) / (hi - lo).clamp(min=1e-8)).clamp(0.0, 1.0)


# --- geometric proposals (no language model) -------------------------------------------


@dataclass(frozen=True)
class ProposalConfig:
    """Configuration of :func:`propose_objects`."""

    plane_distance: float = 0.01
    """RANSAC inlier distance [m] of the support plane."""
    plane_iterations: int = 1000
    """RANSAC iterations."""
    min_height: float = 0.01
    """Gaussians at least this far above the plane [m] can belong to an object."""
    max_height: float = 0.5
    """...and at most this far (shelves, the robot's upper links are cut off)."""
    eps: float = 0.02
    """DBSCAN radius [m]; raised to 2.5 x the median spacing of the points above the plane."""
    min_samples: int = 10
    """DBSCAN core size."""
    min_gaussians: int = 30
    """Clusters smaller than this are not proposed."""
    min_opacity: float = 0.05
    """Nearly transparent Gaussians are ignored."""
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    """World up (+z by convention): which side of the plane is "above"."""


def fit_plane(
    points: np.ndarray, distance: float, iterations: int, seed: int = 0
) -> tuple[np.ndarray, float]:
    """RANSAC plane ``n·p + d = 0`` (unit ``n [3]``, ``d``) of points [M,3] (numpy; open3d's
    ``segment_plane`` is not seedable across versions)."""
    rng = np.random.default_rng(seed)
    best, best_count = (np.array([0.0, 0.0, 1.0]), 0.0), -1
    m = len(points)
    if m < 3:
        raise ValueError(f"proposals: {m} point(s) are too few to fit a support plane")
    for _ in range(iterations):
        a, b, c = points[rng.choice(m, 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            continue
        n = n / norm
        d = -float(n @ a)
        count = int((np.abs(points @ n + d) < distance).sum())
        if count > best_count:
            best, best_count = (n, d), count
    n, d = best
    inl = np.abs(points @ n + d) < distance
    if inl.sum() >= 3:  # least-squares refinement on the inliers
        q = points[inl]
        c = q.mean(0)
        n = np.linalg.svd(q - c)[2][-1]
        d = -float(n @ c)
    return n, d


def propose_objects(
    scene: GaussianScene, config: ProposalConfig = ProposalConfig(), seed: int = 0
) -> list[Selection]:
    """Clusters of Gaussians standing on the support plane, largest first (for picking an
    object by clicking, without a language model). Never mutates the scene."""
    t0 = time.perf_counter()
    with torch.no_grad():
        pts_all = scene.means.detach().cpu().numpy().astype(np.float64)
        opaque = (scene.opacities.detach().cpu() >= config.min_opacity).numpy()
    cand = np.nonzero(opaque)[0]
    if len(cand) < 3:
        return []
    # Fit on a subsample: the plane is the dominant structure, and RANSAC cost scales with M.
    rng = np.random.default_rng(seed)
    fit_idx = cand if len(cand) <= 20_000 else rng.choice(cand, 20_000, replace=False)
    n, d = fit_plane(pts_all[fit_idx], config.plane_distance, config.plane_iterations, seed)
    if n @ np.asarray(config.up) < 0:
        n, d = -n, -d
    height = pts_all[cand] @ n + d
    above = cand[(height >= config.min_height) & (height <= config.max_height)]
    if len(above) == 0:
        return []
    pts = pts_all[above]
    from sklearn.cluster import DBSCAN

    eps = max(config.eps, 2.5 * median_spacing(pts))
    labels = DBSCAN(eps=eps, min_samples=config.min_samples).fit_predict(pts)
    out = []
    for lab in np.unique(labels[labels >= 0]):
        members = above[labels == lab]
        if len(members) < config.min_gaussians:
            continue
        c = pts_all[members].mean(0)
        out.append(
            Selection(
                indices=torch.from_numpy(members).long(),
                scores=torch.ones(len(members)),
                reason=None,
                text=f"proposal {len(out)}",
                level="proposal",
                info={
                    "centroid_m": [round(float(v), 4) for v in c],
                    "height_m": round(float((pts_all[members] @ n + d).max()), 4),
                },
            )
        )
    out.sort(key=len, reverse=True)
    dt = time.perf_counter() - t0
    return [
        Selection(s.indices, s.scores, None, f"proposal {i}", "proposal", dt, s.info)
        for i, s in enumerate(out)
    ]


# --- ground truth on simulated scenes ------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Per-Gaussian majority labels: ids into the name tuples, -1 = never observed."""

    object_names: tuple[str, ...]
    part_names: tuple[str, ...]
    object_ids: np.ndarray  # [N] int16
    part_ids: np.ndarray  # [N] int16

    def object_mask(self, name: str) -> np.ndarray | None:  # [N] bool, None if unknown name
        if name not in self.object_names:
            return None
        return self.object_ids == self.object_names.index(name)

    def part_mask(self, name: str) -> np.ndarray | None:  # "mug/handle"
        if name not in self.part_names:
            return None
        return self.part_ids == self.part_names.index(name)

    @property
    def known(self) -> np.ndarray:  # [N] bool
        return self.object_ids >= 0

    def to_metadata(self) -> dict[str, Any]:
        def pack(a: np.ndarray) -> str:
            return base64.b64encode(a.astype("<i2").tobytes()).decode("ascii")

        return {
            "encoding": "base64 little-endian int16, -1 = unobserved",
            "gaussians": len(self.object_ids),
            "object_names": list(self.object_names),
            "part_names": list(self.part_names),
            "object": pack(self.object_ids),
            "part": pack(self.part_ids),
        }

    @staticmethod
    def from_metadata(meta: dict[str, Any]) -> GroundTruth:
        def unpack(s: str) -> np.ndarray:
            return np.frombuffer(base64.b64decode(s), dtype="<i2").astype(np.int16)

        return GroundTruth(
            tuple(meta["object_names"]),
            tuple(meta["part_names"]),
            unpack(meta["object"]),
            unpack(meta["part"]),
        )


def label_gaussians(
    means: torch.Tensor | np.ndarray,  # [N,3] world
    frames: Sequence[Frame],
    tolerance: float = 0.015,
) -> GroundTruth | None:
    """Majority object and part label of each Gaussian over the labelled ``frames``: a
    Gaussian votes in a view when its centre projects inside the image and its depth is
    within ``tolerance`` [m] of the sensor depth there (visible, not occluded).
    None when no frame has labels."""
    frames = [f for f in frames if f.labels is not None]
    if not frames:
        return None
    p = np.asarray(torch.as_tensor(means).detach().cpu().numpy(), dtype=np.float64)
    n = len(p)
    obj_names: list[str] = []
    part_names: list[str] = []
    for f in frames:
        for nm in f.labels.object_names[1:]:
            if nm not in obj_names:
                obj_names.append(nm)
        for nm in f.labels.part_names[1:]:
            if nm not in part_names:
                part_names.append(nm)
    ov = np.zeros((n, max(len(obj_names), 1)), np.int32)
    pv = np.zeros((n, max(len(part_names), 1)), np.int32)
    for f in frames:
        L = f.labels
        i, uv = visible_pixels(p, f, tolerance)
        u, v = uv[:, 0], uv[:, 1]
        o_map = np.array([-1] + [obj_names.index(x) for x in L.object_names[1:]])
        p_map = np.array([-1] + [part_names.index(x) for x in L.part_names[1:]])
        oid = o_map[L.object_ids[v, u]]
        pid = p_map[L.part_ids[v, u]]
        np.add.at(ov, (i[oid >= 0], oid[oid >= 0]), 1)
        np.add.at(pv, (i[pid >= 0], pid[pid >= 0]), 1)
    oid = np.where(ov.sum(1) > 0, ov.argmax(1), -1).astype(np.int16)
    pid = np.where(pv.sum(1) > 0, pv.argmax(1), -1).astype(np.int16)
    return GroundTruth(tuple(obj_names), tuple(part_names), oid, pid)


def scene_ground_truth(scene: GaussianScene) -> GroundTruth | None:
    """The per-Gaussian labels stored at build time, or None (none, or stale: N changed)."""
    meta = scene.metadata.get("gt_labels")
    if not meta or int(meta.get("gaussians", -1)) != len(scene):
        return None
    return GroundTruth.from_metadata(meta)


def selection_iou(selection: Selection, truth: np.ndarray, known: np.ndarray) -> float | None:
    """3-D IoU of a selection against a ground-truth mask [N], over observed Gaussians; None
    when neither holds an observed Gaussian (nothing to score: a scene whose Gaussians
    missed the target, as random initialisation does, is not a perfect 1.0)."""
    sel = selection.mask(len(truth)).numpy() & known
    gt = truth & known
    union = int((sel | gt).sum())
    return float((sel & gt).sum()) / union if union else None


@torch.no_grad()
def render_selection(
    scene: GaussianScene,
    selection: Selection,
    view: Any,  # splat.optimise.TrainView
    config: Any,  # splat.config.SplatConfig
) -> torch.Tensor:  # -> [h,w] float in [0,1]
    """The selection's share of each pixel's opacity in ``view``: the scene is rendered with
    a one-channel indicator feature (1 on the selection, 0 elsewhere), normalised by alpha.
    Threshold at 0.5 for a 2-D mask (what the tracker samples points from)."""
    from splat.optimise import render_view

    params = dict(scene.params())
    ind = torch.zeros(len(scene), 1, device=scene.device)
    ind[selection.indices.to(scene.device)] = 1.0
    params["latents"] = ind
    out = render_view(params, view, config, with_features=True)
    return (out.features[..., 0] / out.alpha.clamp(min=1e-6)).clamp(0, 1) * (out.alpha > 0.5)
