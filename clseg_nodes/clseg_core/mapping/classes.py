"""Class storage of the map: the class table (per labelled voxel a distribution over the label space).

Owns the label space conventions and the table, not how it is updated (`measurement`) or read
(`raycast`, `segments`):

* the table is a compact numpy array ``(labelled voxels, NUM_CLASSES)`` of log-probabilities (up to
  a per-row constant), plus a cache of each row's top-3 class ids and probabilities, so a ray cast
  gathers 3 ids + 3 probabilities per pixel instead of 41 floats. The cache of a changed row is
  recomputed when the cache is next read (`top_ids`, `top_probs`, `distributions`), not at every
  change: consecutive keyframes touch mostly the same voxels, and a mapper nobody reads between
  keyframes refreshed each of them at every keyframe (a fifth of its time per keyframe, live). The
  values read are the same as an eager refresh's, bit for bit. Only voxels near observed surfaces
  get a row (the grid's ``slot`` attribute is row + 1): ~12 B per allocated voxel + 179 B per labelled voxel instead of 170 B per
  allocated voxel for a dense table;
* class 0 ("unlabeled") is not part of the distribution: its log-probability is -inf; a new row
  starts uniform over the NUM_REAL classes 1..40.
"""
from __future__ import annotations

import math

import numpy as np

from clseg_core.common.nyu40 import NUM_CLASSES

TOP_K = 3
NUM_REAL = NUM_CLASSES - 1          # classes 1..40
REBASE_ABOVE = 1e3                  # a row whose maximum drifted above this is re-based (refresh_rows)


class ClassTable:
    """Rows of log-probabilities with their top-k cache; grows by doubling (initial `capacity` rows)."""

    logp: np.ndarray        # set by _alloc
    _top_ids: np.ndarray    # the cache; read it through top_ids / top_probs, which bring it up to date
    _top_probs: np.ndarray
    _dirty: np.ndarray      # rows whose cache is stale
    _seen: np.ndarray

    def __init__(self, capacity: int) -> None:
        self.n_rows = 0
        self._alloc(capacity)

    @property
    def capacity(self) -> int:
        return self.logp.shape[0]

    def _alloc(self, cap: int, keep: int = 0) -> None:
        """(Re)allocate the class table for cap rows, keeping the first `keep` rows.

        The top-k cache is class-major (TOP_K x cap + 1) with a zero sentinel column at the end, so
        that row -1 ("no label") gathers id 0 / probability 0 without masking.
        """
        logp = np.zeros((cap, NUM_CLASSES), np.float32)
        ids = np.zeros((TOP_K, cap + 1), np.uint8)
        probs = np.zeros((TOP_K, cap + 1), np.float32)
        dirty = np.zeros(cap, bool)              # rows whose cache is stale
        if keep:
            logp[:keep] = self.logp[:keep]
            ids[:, :keep] = self._top_ids[:, :keep]
            probs[:, :keep] = self._top_probs[:, :keep]
            dirty[:keep] = self._dirty[:keep]
        self.logp, self._top_ids, self._top_probs, self._dirty = logp, ids, probs, dirty
        self._seen = np.zeros(cap, bool)         # scratch of mark_changed: the distinct rows of one call
        self._any_dirty = bool(dirty.any())

    @property
    def top_ids(self) -> np.ndarray:
        """TOP_K x (capacity + 1) uint8 class ids of each row's top-k (last column: the zero sentinel)."""
        self.flush()
        return self._top_ids

    @property
    def top_probs(self) -> np.ndarray:
        """TOP_K x (capacity + 1) float32 probabilities of those classes (last column: 0)."""
        self.flush()
        return self._top_probs

    def flush(self) -> None:
        """Recompute the top-k cache of every row changed since it was last read."""
        if self._any_dirty:
            rows = np.flatnonzero(self._dirty[:self.n_rows])
            self._dirty[rows] = False
            self._any_dirty = False
            self.refresh_rows(rows)

    def _ensure_capacity(self, n: int) -> None:
        cap = self.logp.shape[0]
        if n > cap:
            self._alloc(max(2 * cap, n), keep=self.n_rows)

    def rows_for(self, slot_flat: np.ndarray, lin: np.ndarray) -> tuple[np.ndarray, int]:
        """Class-table rows of linear voxel indices (into the grid's flat ``slot`` buffer, which is
        written for new voxels), creating rows (uniform prior) for new voxels."""
        s = slot_flat[lin]
        new = s == 0
        n_new = 0
        if new.any():
            new_lin = np.unique(lin[new])
            n_new = int(new_lin.size)
            first = self.n_rows
            self._ensure_capacity(first + n_new)
            slot_flat[new_lin] = np.arange(first + 1, first + n_new + 1, dtype=np.int32)
            self.logp[first:first + n_new] = -math.log(NUM_REAL)
            self.logp[first:first + n_new, 0] = -np.inf
            self.n_rows += n_new
            s = slot_flat[lin]
        return s.astype(np.int64) - 1, n_new

    def refresh_rows(self, rows: np.ndarray) -> None:
        """Recompute the top-k cache of class-table rows (and keep their log values bounded).

        Rows hold log-probabilities up to a per-row constant; normalising here would cost a second
        pass over 41 floats a row, so only rows whose maximum drifted above 1e3 are re-based.
        The top-k search packs each probability with its class id into one int32 (probabilities are
        >= 0, so their float bits sort like ints; the 6 low mantissa bits carry the id): a top-k is
        then k vectorised max passes instead of a (slow) per-row sort.
        """
        if rows.size == 0:
            return
        G = np.ascontiguousarray(self.logp[rows].T)            # C x n: reductions run along rows
        m = G.max(0)
        E = np.exp(G - m)
        tot = E.sum(0)
        E /= tot
        key = (E.view(np.int32) & np.int32(~63)) | np.arange(NUM_CLASSES, dtype=np.int32)[:, None]
        for j in range(TOP_K):
            best = key.max(0)
            self._top_ids[j, rows] = (best & 63).astype(np.uint8)
            self._top_probs[j, rows] = (best & np.int32(~63)).view(np.float32)
            if j + 1 < TOP_K:
                np.putmask(key, key == best, -1)
        big = m > REBASE_ABOVE
        if big.any():
            self.logp[rows[big]] -= (m[big] + np.log(tot[big]))[:, None]

    def mark_changed(self, rows: np.ndarray) -> None:
        """The rows among `rows` (repeats allowed; e.g. after a class update) changed: their cache is
        recomputed when next read. A row whose maximum drifted above refresh_rows' bound is refreshed
        (and re-based) at once, from the values before re-basing, exactly as an eager refresh did, so that
        the table's values and the cache read later are the same as with a refresh at every change."""
        if rows.size == 0:
            return
        self._seen[rows] = True
        touched = np.flatnonzero(self._seen[:self.n_rows])
        self._seen[touched] = False
        big = touched[self.logp[touched].max(1) > REBASE_ABOVE]
        self._dirty[touched] = True
        self._any_dirty = True
        if big.size:
            self._dirty[big] = False
            self.refresh_rows(big)

    def normalised_logp(self, rows: np.ndarray) -> np.ndarray:
        """Rows normalised (log of a distribution summing to 1), in float32 like the table: within a few float32
        steps of a float64 log-sum-exp, at 2.4 times its speed (every map update normalises every labelled voxel
        of the blocks it carries, 17,000 rows a 320x240 keyframe)."""
        # The row's maximum first, then the log-sum: rows drift up to 1e3 before they are re-based (refresh_rows),
        # where subtracting max + log-sum in one go would round at 1e3's float32 step (6e-5).
        g = self.logp[rows]
        g = g - g.max(1, keepdims=True)
        return g - np.log(np.exp(g).sum(1, keepdims=True))

    def distributions(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(probabilities N x NUM_CLASSES float32, top-1 labels uint8) of existing rows."""
        lp = self.logp[rows]
        lp = lp - lp.max(1, keepdims=True)
        e = np.exp(lp)
        return e / e.sum(1, keepdims=True), self.top_ids[0, rows]   # top_ids: the cache brought up to date
