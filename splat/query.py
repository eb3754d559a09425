"""Open-vocabulary object and part queries on a feature-distilled scene, and the
:class:`Selection` every way of picking Gaussians returns (geometric proposals live in
``splat.proposals``, ground truth in ``splat.ground_truth``).

Query (paper §3.4, released code's working values): decode every Gaussian's latent with the
object head, take the cosine similarity to the positive text and the negatives ("object",
"things", plus the user's), softmax over them with a temperature, keep the Gaussians whose
positive probability exceeds τ, and drop spatial outliers with DBSCAN. Each separate cluster
that is not a fragment is an instance (two mugs): all are returned, ranked, and one is
selected only when it is alone or the caller names it. A part query does the same with the
part head, restricted to the object's (instance's) Gaussians, and keeps its best cluster.
Nothing here mutates the scene: everything runs under ``no_grad`` on read-only views of its
tensors.

Speed: for the two-layer :class:`~splat.features.distill.FeatureDecoder` the cosines are
computed without materialising the C-dimensional features: with hidden ``h``, head
``W [C,H], b [C]`` and unit text ``t``, ``f·t = h·(Wᵀt) + b·t`` and
``|f|² = hᵀ(WᵀW)h + 2h·(Wᵀb) + |b|²``, so the cost is O(N·H²) instead of O(N·H·C).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from robot_io.geometry import median_spacing
from robot_io.suggestion import Suggestion, round_down, round_up
from splat.features.distill import FeatureDecoder, head_gram, head_norm_sq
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
    object_eps_m: float = 0.015
    """DBSCAN radius for objects (released code: 0.015); raised to ``eps_spacing`` times
    the scene's median Gaussian spacing when that is larger (sparse CPU-sized scenes)."""
    object_min_samples: int = 10
    """DBSCAN core size for objects (released code: 10)."""
    part_eps_m: float = 0.02
    """DBSCAN radius for parts (released code: 0.02), raised like ``object_eps_m``."""
    part_min_samples: int = 15
    """DBSCAN core size for parts (released code: 15); lowered to a third of the
    candidates when there are fewer, so a small part is not all noise."""
    eps_spacing: float = 2.5
    """Minimum DBSCAN radius in units of the median nearest-neighbour spacing."""
    keep: str = "similar"
    """How DBSCAN clusters are ranked into instances: ``"similar"``, by their similarity mass
    above the floor (the sum over a cluster's Gaussians of ``cos - min_similarity``, i.e.
    size x mean margin); ``"largest"``, by their number of Gaussians (the released code);
    ``"all"``, every cluster as one instance (all mugs), only noise dropped. "largest" lost
    the screwdriver to the robot's arm in two of 24 bench arrangements: 650 arm Gaussians
    decoded at cosine ~0.68 (just over the floor), the screwdriver's 100 at ~0.99; by mass
    the screwdriver's 34 beats the arm's 20."""
    instance_mass_ratio: float = 0.3
    """A cluster after the first is another instance of the word (not a fragment) when its
    similarity mass is at least this share of the first's: two copies of one object give
    ~1 (0.97 on a simulated two-mug table); a DBSCAN-split mug handle holds 8-20 % of the
    mug's Gaussians at the same cosine (sim mug: 34-45 of ~460; the test toy: 60 of 310); a
    smaller object of the same word (a 6 cm cup beside an 8 cm mug) has ~(6/8)² = 56 % of
    its surface. Lesser clusters are dropped, as before instances existed."""
    instance_margin_ratio: float = 0.5
    """...and when its mean margin above the floor is at least this share of the first's:
    another copy decodes alike, a look-alike does not (the arm above: 0.03 against 0.34)."""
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
            and self.object_eps_m > 0
            and self.part_eps_m > 0
            and self.object_min_samples >= 1
            and self.part_min_samples >= 1
            and self.keep in KEEP_MODES
            and 0 <= self.instance_mass_ratio <= 1
            and 0 <= self.instance_margin_ratio <= 1
            and self.chunk >= 1
            and all(
                m is None or -1 <= m <= 1 for m in (self.min_similarity, self.part_min_similarity)
            )
        )
        if not ok:
            raise ValueError(f"QueryConfig: invalid values {self}")


@dataclass(frozen=True, eq=False)
class Instance:
    """One separate cluster (one copy of the object) that an object query matched."""

    indices: torch.Tensor  # [M] int64 into the scene
    scores: torch.Tensor  # [M] float32 positive probability
    centroid_m: tuple[float, float, float]  # mean of its Gaussians' centres, world
    similarity: float  # median cosine of its Gaussians to the text
    mass: float  # sum over its Gaussians of (cosine - floor): what ranks instances

    def __len__(self) -> int:
        return int(self.indices.numel())

    def summary(self) -> dict[str, Any]:
        return {
            "count": len(self),
            "centroid_m": [round(v, 4) for v in self.centroid_m],
            "similarity": round(self.similarity, 4),
            "score_mean": round(float(self.scores.mean()), 4) if len(self) else 0.0,
            "mass": round(self.mass, 3),
        }


@dataclass(frozen=True, eq=False)
class Selection:
    """Gaussians chosen by a query: ``indices [M]`` into the scene and their ``scores [M]``.

    ``reason`` is None for a normal non-empty answer, else why it is empty (or a note).
    An empty answer's ``info`` says which ``stage`` dropped everything ("similarity floor",
    "object threshold" / "part threshold", "DBSCAN clustering", "object", "candidates"), its numbers
    (``candidates``, ``above_threshold``, ``above_floor``, ``best_score``, ...), and a
    ``suggestion`` (:class:`~robot_io.suggestion.Suggestion` or None): the setting's value
    to try, computed from the scores so that the query then keeps a cluster.
    ``instances``: every separate copy an object query matched, best first; the selection
    is one of them, or none (empty, :attr:`ambiguous`) when there are several and the
    caller did not say which.
    """

    indices: torch.Tensor  # [M] int64
    scores: torch.Tensor  # [M] float32 (positive probability; 1 for proposals)
    reason: str | None = None
    text: str = ""
    level: str = "object"  # "object" | "part" | "proposal"
    seconds: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    instances: tuple[Instance, ...] = ()

    def __len__(self) -> int:
        return int(self.indices.numel())

    @property
    def empty(self) -> bool:
        return len(self) == 0

    @property
    def ambiguous(self) -> bool:
        """Several instances matched and none was chosen."""
        return self.empty and len(self.instances) > 1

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


KEEP_MODES = ("similar", "largest", "all")


def dbscan_labels(points: np.ndarray, eps: float, min_samples: int) -> np.ndarray:
    """scikit-learn DBSCAN cluster label of each point ``[M,3]`` -> ``[M]`` (-1 = noise)."""
    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    from sklearn.cluster import DBSCAN

    return DBSCAN(eps=eps, min_samples=min_samples).fit_predict(points)


def rank_clusters(
    labels: np.ndarray,  # [M] DBSCAN labels, -1 = noise
    keep: str = "largest",
    weights: np.ndarray | None = None,  # [M] >= 0, for keep="similar"
) -> list[np.ndarray]:  # -> [K] of [m_k] int64 positions into labels, best first
    """The clusters best first: by the sum of ``weights`` (``"similar"``; ties: the larger),
    by size (``"largest"``), or every cluster merged into one (``"all"``); noise is dropped."""
    if keep not in KEEP_MODES:
        raise ValueError(f"rank_clusters: keep must be one of {KEEP_MODES}, got {keep!r}")
    if keep == "similar" and (weights is None or len(weights) != len(labels)):
        raise ValueError(
            f"rank_clusters: keep='similar' needs one weight per point ({len(labels)}), got "
            f"{None if weights is None else len(weights)}"
        )
    good = labels >= 0
    if not good.any():
        return []
    if keep == "all":
        return [np.nonzero(good)[0]]
    size = np.bincount(labels[good]).astype(np.float64)
    if keep == "largest":
        order = np.argsort(-size, kind="stable")
    else:
        mass = np.bincount(labels[good], weights=np.asarray(weights, np.float64)[good])
        order = np.lexsort((size, mass))[::-1]  # the most similarity; ties go to the larger
    return [np.nonzero(labels == k)[0] for k in order if size[k] > 0]


def distinct_instances(
    masses: Sequence[float],  # [K] similarity mass of each ranked cluster
    sizes: Sequence[int],  # [K] its Gaussian count
    mass_ratio: float,
    margin_ratio: float,
) -> list[int]:
    """Which ranked clusters are separate instances of the word: the first, and each later
    one with at least ``mass_ratio`` of the first's mass and ``margin_ratio`` of its mean
    margin (mass / size); the rest are fragments or look-alikes (QueryConfig)."""
    if not len(masses):
        return []
    m0, s0 = float(masses[0]), max(int(sizes[0]), 1)
    return [0] + [
        k
        for k in range(1, len(masses))
        if masses[k] >= mass_ratio * m0
        and masses[k] / max(int(sizes[k]), 1) >= margin_ratio * m0 / s0
    ]


def dbscan_keep(
    points: np.ndarray,  # [M,3]
    eps: float,
    min_samples: int,
    keep: str = "largest",
    weights: np.ndarray | None = None,  # [M] >= 0, for keep="similar"
) -> np.ndarray:  # -> [M] bool
    """Points that DBSCAN puts in a cluster (``"all"``), in the largest one (``"largest"``)
    or in the one with the largest sum of ``weights`` (``"similar"``; ties: the larger)."""
    out = np.zeros(len(points), dtype=bool)
    ranked = rank_clusters(dbscan_labels(points, eps, min_samples), keep, weights)
    if ranked:
        out[ranked[0]] = True
    return out


# The settings an empty query names, per head (operator words say what they are).
_SETTINGS = {
    "object": {
        "threshold": "QueryConfig.object_threshold",
        "floor": "QueryConfig.min_similarity",
        "eps": "QueryConfig.object_eps_m",
    },
    "part": {
        "threshold": "QueryConfig.part_threshold",
        "floor": "QueryConfig.part_min_similarity",
        "eps": "QueryConfig.part_eps_m",
    },
}


def _clusters(
    points: np.ndarray,  # [M,3]
    eps: float,
    min_samples: int,
    keep: str,
    weights: np.ndarray,  # [M] similarity margins
) -> tuple[list[np.ndarray], int]:  # ranked clusters (rank_clusters), the core size used
    """The query's DBSCAN: the core size is at most a third of the points, and retried once
    at a third of it when nothing clusters."""
    ms = max(1, min(min_samples, len(points) // 3))
    labels = dbscan_labels(points, eps, ms)
    if not (labels >= 0).any() and ms > 3:
        # A thin part (a handle: about one Gaussian across at ~1 cm spacing) has few
        # neighbours within eps even where it is solid; density fitted to surfaces
        # would drop it whole, so try once more at a third of the density.
        ms = max(3, ms // 3)
        labels = dbscan_labels(points, eps, ms)
    return rank_clusters(labels, keep, weights), ms


def _best_size(ranked: list[np.ndarray]) -> int:
    return len(ranked[0]) if ranked else 0


def _cluster_radius(points: np.ndarray, min_samples: int) -> float:  # points [M,3]
    """The smallest DBSCAN radius at which some point is a core point (has ``min_samples``
    points, itself included, within it): the least distance to a (min_samples-1)-th
    neighbour."""
    if min_samples <= 1 or len(points) < min_samples:
        return 0.0 if min_samples <= 1 else float("inf")
    from scipy.spatial import cKDTree

    d, _ = cKDTree(points).query(points, k=min_samples)
    return float(d[:, min_samples - 1].min())


def _suggest(
    stage: str,
    setting: str,
    current: float,
    values: torch.Tensor,  # [K] what the threshold is applied to, of the Gaussians it may keep
    min_samples: int,
    clustered_at: Any,  # threshold -> Gaussians in the best cluster the query would then keep
    lower_bound: float,
    strict: bool,  # kept: value > threshold (else >=)
) -> Suggestion | None:
    """A lower threshold that keeps the fewest best Gaussians that still form a cluster:
    the ``min_samples`` best, else twice as many, ... up to all (None: not even all do)."""
    v = torch.sort(values.float().cpu(), descending=True).values
    if not len(v):
        return None
    k = max(1, min(len(v), min_samples))
    while True:
        x = max(lower_bound, round_down(float(v[k - 1]), 0.01))
        for t in (x, max(lower_bound, round(x - 0.01, 10))):  # float32 ties: a step lower
            n = int((v > t).sum() if strict else (v >= t).sum())
            if n and clustered_at(t):
                return Suggestion(stage, setting, current, t, n, "Gaussians")
        if k == len(v):
            return None
        k = min(len(v), 2 * k)


def _suggest_radius(
    setting: str,
    current: float,
    radius: float,  # the least radius at which a core point exists
    cluster_at: Any,  # radius -> Gaussians in the best cluster
) -> Suggestion | None:
    """The DBSCAN radius, in whole millimetres, at which the kept Gaussians form a cluster."""
    if not np.isfinite(radius):
        return None
    x = round_up(radius, 0.001)
    for t in (x, round(x + 0.001, 10)):  # float ties at the rounded radius: a step more
        n = cluster_at(t)
        if n:
            return Suggestion("DBSCAN clustering", setting, current, t, n, "Gaussians")
    return None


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


# Bins of the score histogram a selection carries (info["histogram"]), over [0, 1]: one per
# step of the page's threshold sliders (0.01).
SCORE_BINS = 100


def above_threshold(histogram: Sequence[int], threshold: float) -> int:
    """How many of a selection's scored Gaussians a ``threshold`` keeps (score > it), from
    its ``info["histogram"]``: exact at multiples of the bin width."""
    k = round(float(threshold) * len(histogram))
    return int(sum(histogram[max(0, min(k, len(histogram))) :]))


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
        dbscan_labels(np.zeros((4, 3)), 0.01, 2)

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
        instance: int | None,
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
            return Selection.nothing(
                f"no {head} candidates to search for {text!r}", text, level, stage="candidates"
            )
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
        beats = p > threshold
        keep = beats & similar
        best = float(p.max()) if len(p) else 0.0
        best_cos = float(cos[:, 0].max()) if len(p) else -1.0
        names = _SETTINGS[head]
        an = "an" if head == "object" else "a"
        # The threshold slider's histogram: the score of every candidate that resembles the
        # word, in bins as wide as the slider's step (so a count above any slider value is
        # exact): how many Gaussians a threshold keeps, before the clustering.
        hist = torch.histc(p[similar].float(), bins=SCORE_BINS, min=0.0, max=1.0)
        numbers = {
            "histogram": [int(v) for v in hist.tolist()],
            "candidates": len(idx),
            "above_threshold": int(beats.sum()),
            "above_floor": int(similar.sum()),
            "best_score": best,
            "similarity": best_cos,
            "min_similarity": floor,
            "threshold": threshold,
        }
        eps_setting, eps = eps, max(eps, cfg.eps_spacing * self.spacing())

        def clustered(mask: torch.Tensor) -> int:  # mask [M] bool
            """Gaussians in the best cluster of those ``mask`` keeps (0: none), as below."""
            pts_m = self.scene.means.detach()[idx[mask]].cpu().numpy()
            w = (cos[:, 0][mask].cpu() - floor).clamp(min=0).numpy()
            return _best_size(_clusters(pts_m, eps, min_samples, cfg.keep, w)[0])

        if not bool(keep.any()) and (not bool(similar.any()) or bool(beats.any())):
            if not bool(beats.any()):
                why = (
                    f"no Gaussian has {an} {head} cosine to it at the similarity floor {floor:.2f} "
                    f"({names['floor']}; best cosine {best_cos:.2f}) nor beats the negatives "
                    f"(best score {best:.2f} <= τ={threshold}), so the word is probably not in "
                    "the scene"
                )
                tip = None
            else:
                best_in = float(cos[:, 0][beats].max())
                why = (
                    f"the {int(beats.sum())} Gaussian(s) that beat the negatives have {an} {head} "
                    f"cosine of at most {best_in:.2f} to it, below the similarity floor "
                    f"{floor:.2f} ({names['floor']}), so the word is probably not in the scene"
                )
                tip = _suggest(
                    "similarity floor",
                    names["floor"],
                    floor,
                    cos[:, 0][beats],
                    min_samples,
                    lambda v: clustered(beats & (cos[:, 0] >= v)),
                    lower_bound=-1.0,
                    strict=False,
                )
                if tip is not None:
                    why += (
                        f"; if it is, lower the floor to {tip.suggested:.2f} to keep the "
                        f"{tip.keeps} Gaussians that resemble it most"
                    )
            return Selection.nothing(
                f"nothing in the scene resembles {text!r}: {why}",
                text,
                level,
                **numbers,
                stage="similarity floor",
                suggestion=tip,
                seconds=time.perf_counter() - t0,
            )
        if not bool(keep.any()):
            tip = _suggest(
                f"{head} threshold",
                names["threshold"],
                threshold,
                p[similar],
                min_samples,
                lambda v: clustered(similar & (p > v)),
                lower_bound=0.0,
                strict=True,
            )
            how = "try another word or fewer negatives"
            if tip is not None:
                how = (
                    f"lower the {head} threshold to {tip.suggested:.2f} to keep the {tip.keeps} "
                    f"Gaussians that scored above it, or {how}"
                )
            return Selection.nothing(
                f"no Gaussian matches {text!r} against the negatives: the best {head} score is "
                f"{best:.2f}, at or below the {head} threshold τ={threshold} "
                f"({names['threshold']}); {how}",
                text,
                level,
                **numbers,
                stage=f"{head} threshold",
                suggestion=tip,
                seconds=time.perf_counter() - t0,
            )
        sel, score = idx[keep], p[keep]
        pts = self.scene.means.detach()[sel].cpu().numpy()
        # How far above the floor each kept Gaussian is: what ranks the clusters.
        cos_kept = cos[:, 0][keep].cpu()
        margin = (cos_kept - floor).clamp(min=0).numpy()
        ranked, ms = _clusters(pts, eps, min_samples, cfg.keep, margin)
        if not ranked:
            tip = _suggest_radius(
                names["eps"],
                eps_setting,
                _cluster_radius(pts, ms),
                lambda v: _best_size(_clusters(pts, v, min_samples, cfg.keep, margin)[0]),
            )
            how = ""
            if tip is not None:
                how = (
                    f"; raise the {head} clustering radius to {tip.suggested * 100:.1f} cm to keep "
                    f"a cluster of {tip.keeps} of them"
                )
            return Selection.nothing(
                f"{int(keep.sum())} Gaussian(s) scored above τ={threshold} for {text!r} but "
                f"they are scattered: DBSCAN found no cluster among them at a radius of "
                f"{eps * 100:.1f} cm ({names['eps']}) with {ms} neighbours{how}",
                text,
                level,
                **numbers,
                stage="DBSCAN clustering",
                suggestion=tip,
                eps_m=eps,
                min_samples=ms,
                kept=int(keep.sum()),
                seconds=time.perf_counter() - t0,
            )
        masses = [float(margin[c].sum()) for c in ranked]
        if head == "object":
            keep_k = distinct_instances(
                masses, [len(c) for c in ranked], cfg.instance_mass_ratio, cfg.instance_margin_ratio
            )
        else:  # a part is searched within one instance already: its best cluster
            keep_k = [0]
        sel_cpu, score_cpu = sel.cpu(), score.float().cpu()
        instances = tuple(
            Instance(
                indices=sel_cpu[ranked[k]],
                scores=score_cpu[ranked[k]],
                centroid_m=tuple(float(v) for v in pts[ranked[k]].mean(0)),
                similarity=float(cos_kept[ranked[k]].median()),
                mass=masses[k],
            )
            for k in keep_k
        )
        info = {
            "histogram": numbers["histogram"],
            "candidates": len(idx),
            "above_threshold": int(keep.sum()),
            "eps_m": eps,
            "min_samples": ms,
            "best_score": best,
            "best_similarity": best_cos,
            "min_similarity": floor,
            "instances": len(instances),
        }
        n = len(instances)
        if instance is None and n > 1:
            return Selection(
                torch.zeros(0, dtype=torch.long),
                torch.zeros(0),
                f"{n} instances of {text!r}: choose one",
                text,
                level,
                time.perf_counter() - t0,
                info,
                instances,
            )
        k = 0 if instance is None else instance
        if not 0 <= k < n:
            raise QueryError(
                f"instance {k} of {text!r}: the query found {n} instance(s), numbered "
                f"0..{n - 1}; choose one of those"
            )
        chosen = instances[k]
        return Selection(
            indices=chosen.indices,
            scores=chosen.scores,
            reason=None,
            text=text,
            level=level,
            seconds=time.perf_counter() - t0,
            info={**info, "instance": k, "similarity": chosen.similarity},
            instances=instances,
        )

    def object(
        self, text: str, negatives: Sequence[str] = (), instance: int | None = None
    ) -> Selection:
        """The Gaussians of the object ``text`` (empty Selection with a reason if none).

        Every separate instance is listed in the result (best first). With one instance it
        is selected; with several, ``instance=K`` selects the K-th and None selects none
        (:attr:`Selection.ambiguous`). A K that is not one of them is a QueryError; with
        no instance at all, the result is the empty selection and its reason."""
        if instance is not None and type(instance) is not int:
            raise QueryError(f"instance must be an integer index, got {instance!r}")
        c = self.config
        return self._select(
            text,
            negatives,
            "object",
            None,
            c.object_threshold,
            c.object_eps_m,
            c.object_min_samples,
            instance,
        )

    def part(self, text: str, within: Selection, negatives: Sequence[str] = ()) -> Selection:
        """The Gaussians of part ``text`` among ``within``'s (the object's) Gaussians."""
        c = self.config
        if within.empty:
            text = _clean_text(text, "part")
            return Selection.nothing(
                f"no part {text!r}: the object selection is empty ({within.reason})",
                text,
                "part",
                stage="object",
                suggestion=within.info.get("suggestion"),
            )
        return self._select(
            text,
            negatives,
            "part",
            within.indices,
            c.part_threshold,
            c.part_eps_m,
            c.part_min_samples,
            0,
        )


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
