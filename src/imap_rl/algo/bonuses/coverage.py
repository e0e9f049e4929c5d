"""State-coverage (SC) and policy-coverage (PC) bonuses: kNN particle entropy over a reference set.

* SC: Y = the most recent states, the current batch included (a FIFO of 10,000).
* PC: Y = every state seen so far (the current batch included), a FIFO capped at
  ``capacity`` (reference up to 3·10^6).

Points are the adversary's normalised observations, stored as normalised when inserted.

PC can be *streamed*: :meth:`PolicyCoverage.begin`, then :meth:`~PolicyCoverage.feed` the
batch's points as they are collected, then :meth:`~PolicyCoverage.finish`. Once the history
is large (IVF backend), the background kNN worker searches each fed chunk against the
history while the simulation runs; ``finish`` adds the batch's neighbours among itself
(routed by the same IVF centroids, so the merged answer is that of an index holding
history and batch) and leaves the index update (eviction, insertion, retraining) to the
worker, where it overlaps the PPO update. Calling the estimator with a whole batch runs the
same steps at once, so both give the same bonuses.

:class:`CoverageBonus` is either estimator (or, in games, a mix of two) as the trainer's bonus.
"""

from __future__ import annotations

from concurrent.futures import Future
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from .base import Bonus, CollectedStep, Normalisers
from .buffer import StateBuffer
from .config import BonusConfig

if TYPE_CHECKING:
    from ..rollout import Rollout
from .knn import EXACT_BELOW, NPROBE, GrowingIndex, background, bonus_from_distances, knn_distances, particle_bonus

#: Fed points per background search job.
CHUNK = 2048
#: Stream (search in the background while collecting) once history size × dimension reaches
#: this. It was 10^7 (Hopper from ~10^6 states) while a small history's bonus seemed cheaper
#: after collection; with the critics fitted in their own process, streaming from the start
#: gave Hopper IMAP-PC updates of 1.33–1.54 s against 1.30–1.62 s (medians 1.35 / 1.53 s, four
#: interleaved rounds; docs/performance.md), so it now streams whenever the IVF backend is on
#: (below ``EXACT_BELOW`` states the search is exact and runs after collection).
STREAM_FROM = 0


class StateCoverage:
    """SC: entropy of the current state distribution, over the ``recent`` most recent states (the
    current batch included, as the authors' 10^4-state cache holds it; a batch larger than that
    is its own reference set)."""

    def __init__(self, dim: int, k: int = 10, recent: int = 10_000):
        self.k = k
        self.recent = StateBuffer(recent, dim)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        self.recent.add(points)
        reference = self.recent.view() if len(points) <= self.recent.capacity else points
        return particle_bonus(points, reference, self.k)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return self.recent.state_dict()

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        self.recent.load_state_dict(d)


class PolicyCoverage:
    """PC: entropy of the policy cover, i.e. of all past states (capped FIFO history)."""

    def __init__(
        self,
        dim: int,
        k: int = 10,
        capacity: int = 1_000_000,
        *,
        exact_below: int = EXACT_BELOW,
        nprobe: int = NPROBE,
        seed: int = 0,
        lists: str = "float32",
    ):
        self.k = k
        self.history = StateBuffer(capacity, dim)
        self.index = GrowingIndex(dim, exact_below=exact_below, nprobe=nprobe, seed=seed, k=k + 1, lists=lists)
        self._fed: list[np.ndarray] = []
        self._queued = 0  # fed points already handed to the worker
        self._jobs: list[Future] = []
        self._streaming = False
        self._maintenance: Future | None = None

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """The bonuses of a batch (which joins the history): the streamed path in one call."""
        self.begin(len(points))
        self.feed(points)
        out = self.finish()
        self.wait()
        return out

    def _exact(self, points: np.ndarray) -> np.ndarray:
        self.history.add(points)  # Algorithm 1: B = B ∪ D, then the bonus
        self.index.sync(self.history, points)
        return self.index.search(points, self.history.view(), self.k + 1)

    # ------------------------------------------------------------- streaming
    @property
    def worth_streaming(self) -> bool:
        return self.history.size * self.history.dim >= STREAM_FROM

    def begin(self, n: int) -> None:
        """A batch of ``n`` points will be fed: evict (from the index) what its insertion will evict."""
        self._fed, self._queued, self._streaming = [], 0, True
        first = self.history.first_id + max(0, self.history.size + n - self.history.capacity)
        self._jobs = [background().submit(self.index.evict_below, first)]

    def feed(self, points: np.ndarray) -> None:
        """The next points of the batch (normalised), in batch order."""
        self._fed.append(np.ascontiguousarray(points, np.float32))
        if sum(len(x) for x in self._fed) - self._queued >= CHUNK:
            self._submit()

    def _submit(self) -> None:
        pending = np.concatenate(self._fed)[self._queued :]
        if len(pending):
            self._jobs.append(background().submit(self.index.search_chunk, pending, self.k + 1))
            self._queued += len(pending)

    def finish(self) -> np.ndarray:
        """The bonuses of the fed batch (which joins the history)."""
        return bonus_from_distances(self.finish_distances())

    def finish_distances(self) -> np.ndarray:
        """The distances of the fed batch's points to their k + 1 nearest neighbours in history ∪ batch
        (column 0: the point itself); the batch joins the history."""
        if not self._streaming:
            raise RuntimeError("PolicyCoverage.finish() without begin()")
        self._submit()
        found = [j.result() for j in self._jobs[1:]]  # [0] is the eviction
        points = np.concatenate(self._fed)
        self._fed, self._jobs, self._streaming = [], [], False
        if not found or any(f is None for f in found):  # exact backend when the batch began
            self.wait()
            return self._exact(points)
        d2, ids, probes, coarse = (np.concatenate([f[i] for f in found]) for i in range(4))
        own = self.index.search_within(points, self.history.total, self.k + 1, probes, coarse)
        self.index.end_chunks()
        if own is None:  # the batch varies in a dimension constant in the index: retrain it with that dimension
            self.wait()
            return self._exact(points)
        own_d2, own_ids = own
        d2, ids = np.concatenate([d2, own_d2], 1), np.concatenate([ids, own_ids], 1)
        d2[ids < 0] = np.inf
        d2.partition(self.k, axis=1)
        d2 = np.sort(d2[:, : self.k + 1], axis=1)
        self.history.add(points)
        short = ~np.isfinite(d2).all(1)  # probed lists held fewer than k + 1 points: answer those exactly
        if short.any():
            d2[short] = knn_distances(points[short], self.history.view(), self.k + 1) ** 2
        self._maintenance = background().submit(self.index.sync, self.history, points, probes[:, 0])
        return np.sqrt(np.maximum(d2, 0.0))

    def wait(self) -> None:
        """Let the worker finish this estimator's index update (before reading or replacing it)."""
        for j in self._jobs[:1]:
            j.result()
        if self._maintenance is not None:
            self._maintenance.result()
            self._maintenance = None

    def state_dict(self) -> dict[str, object]:
        self.wait()
        return {**self.history.state_dict(), "index": self.index.state_dict()}

    def load_state_dict(self, d: dict[str, object]) -> None:
        self.wait()
        self.history.load_state_dict(d)  # type: ignore[arg-type]
        self.index = GrowingIndex(
            self.index.dim,
            exact_below=self.index.exact_below,
            nprobe=self.index.max_nprobe,
            seed=self.index.seed,
            k=self.index.k,
            lists=self.index.lists,
        )
        if "index" in d:  # the index as it was: the same lists, the same answers
            self.index.load_state_dict(d["index"], self.history)  # type: ignore[arg-type]
        else:  # older checkpoints: retrained over the restored history
            self.index.sync(self.history, self.history.view()[:0])


class CoverageBonus(Bonus):
    """IMAP-SC / IMAP-PC as the trainer's :class:`~.base.Bonus`: the kNN bonus of the states named by
    ``BonusConfig.scored_state``; in games ``(1-ξ)·b(adversary) + ξ·b(victim)``.

    PC points of a batch are normalised with the statistics as they stood when its collection began
    (the first batch: as they stand at its end), so that they can be fed while the simulation runs;
    with ``pc_background`` and a large enough history they are (the streamed path above)."""

    active = True

    def __init__(self, method: str, obs_dim: int, victim_obs_dim: int, cfg: BonusConfig, xi: float):
        self.method, self.cfg, self.xi = method, cfg, xi
        self.current = cfg.scored_state == "current"  # score s_t (else s_{t+1})

        def make(d: int) -> StateCoverage | PolicyCoverage:
            if method == "sc":
                return StateCoverage(d, cfg.k, cfg.sc_recent)
            return PolicyCoverage(d, cfg.k, cfg.pc_capacity, lists=cfg.pc_lists)

        self.coverage: list[tuple[float, str, Any]] = []
        if xi < 1:
            self.coverage.append((1 - xi, "adversary", make(obs_dim)))
        if xi > 0:
            self.coverage.append((xi, "victim", make(victim_obs_dim)))
        self.feeds_victim = any(source == "victim" for _, source, _ in self.coverage)
        self._frozen: Normalisers | None = None
        self._streaming = False

    def start_batch(self, steps: int, update: int, norms: Normalisers) -> None:
        self._frozen = norms.frozen() if self.method == "pc" and update > 0 else None
        self._streaming = (
            self._frozen is not None
            and self.cfg.pc_background
            and all(est.worth_streaming for _, _, est in self.coverage)
        )
        if self._streaming:
            for _, _, est in self.coverage:
                est.begin(steps)

    def observe(self, step: CollectedStep) -> None:
        if not self._streaming:
            return
        assert self._frozen is not None
        if self.current:
            states, victim_states = step.obs, step.victim_now
        else:
            states, victim_states = self._frozen.adversary_view(step.next_obs), step.victim_next
        victim = self._frozen.victim_view(victim_states) if self.feeds_victim else None
        for _, source, est in self.coverage:
            est.feed(states if source == "adversary" else victim)

    def rewards(self, batch: Rollout, norms: Normalisers, policy: Any) -> np.ndarray:
        if self._streaming:  # the states were fed while collecting
            self._streaming = False
            out: Any = None
            for w, _, est in self.coverage:
                part = est.finish()
                out = w * part.astype(np.float64) if out is None else out + w * part
            return out
        f = self._frozen or norms
        if self.current:  # s_t as the policy saw it (normalised when collected)
            states, victim_states = batch.flat("obs"), f.victim_view(batch.flat("vnow"))
        else:
            states, victim_states = f.adversary_view(batch.flat("next")), f.victim_view(batch.flat("vnext"))
        return self.score(states, victim_states)

    def score(self, states: np.ndarray, victim_states: np.ndarray) -> np.ndarray:
        """The mixed bonus of a batch of normalised states (which join the estimators' reference sets)."""
        out = np.zeros(len(states))
        for w, source, est in self.coverage:
            out += w * est(states if source == "adversary" else victim_states)
        return out

    def state_dict(self) -> dict[str, Any]:
        return {f"coverage.{i}": est.state_dict() for i, (_, _, est) in enumerate(self.coverage)}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        for i, (_, _, est) in enumerate(self.coverage):
            est.load_state_dict(d[f"coverage.{i}"])
