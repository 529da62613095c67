"""Paths as words, in batch: candidate segment lengths for many pose pairs, their end poses, the fastest.

A word is a string of segment kinds, ``L`` (a turn to port), ``S`` (straight) and ``R``
(a turn to starboard), with a signed length for each segment: positive swimming forwards,
negative backwards. NED frame: x north, y east, the heading psi from north towards east. A
segment of kind k (-1, 0, +1 for L, S, R) and signed length l on a circle of radius R moves
the pose by

    x' = cos(psi),  y' = sin(psi),  psi' = k / R      (' = d/dl),

so a starboard arc forwards increases psi, and an arc's centre always lies on the side its
letter names, forwards or backwards (backwards on an R arc psi decreases). The Dubins and
Reeds-Shepp modules produce :class:`WordSet` candidates for N pose pairs at once;
:func:`fastest` keeps the fastest candidate that, integrated to its end pose in closed form,
ends on the goal.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kbctrl.model.geometry import ssa

MAX_SEGMENTS = 5
KAPPA = {"L": -1, "S": 0, "R": 1}
END_TOL = 1e-6
"""Largest miss of a candidate's end pose from the goal (m, and rad for the heading)."""
ZERO_LENGTH_M = 1e-9
"""Segments shorter than this are dropped when a word becomes a Path."""


def swap_sides(word: str) -> str:
    """The mirror image's word: L and R exchanged."""
    return word.translate(str.maketrans("LR", "RL"))


@dataclass(frozen=True)
class WordSet:
    """Candidate words for N pose pairs.

    Attributes
    ----------
    words : tuple of str
        W words, each of at most :data:`MAX_SEGMENTS` letters.
    lengths_m : (W, N, MAX_SEGMENTS) ndarray
        Signed segment lengths (m; + forwards, - backwards), zero past a word's end, NaN
        where the word has no solution for that pair.
    radius_m : (W,) ndarray
        The arcs' radius for each word.
    """

    words: tuple[str, ...]
    lengths_m: np.ndarray
    radius_m: np.ndarray

    @staticmethod
    def from_unit(words: list[str], lengths: list[np.ndarray], radius_m: float) -> WordSet:
        """Candidates from lengths in radii (one (N, n_segments) array per word, NaN where invalid)."""
        n = lengths[0].shape[0]
        out = np.zeros((len(words), n, MAX_SEGMENTS))
        for i, (w, lw) in enumerate(zip(words, lengths)):
            out[i, :, :len(w)] = lw * radius_m
        return WordSet(tuple(words), out, np.full(len(words), float(radius_m)))

    def __add__(self, other: WordSet) -> WordSet:
        return WordSet(self.words + other.words, np.concatenate([self.lengths_m, other.lengths_m]),
                       np.concatenate([self.radius_m, other.radius_m]))

    @property
    def kappa(self) -> np.ndarray:
        """(W, MAX_SEGMENTS) turn signs: -1 port, 0 straight (or past the word's end), +1 starboard."""
        k = np.zeros((len(self.words), MAX_SEGMENTS))
        for i, w in enumerate(self.words):
            k[i, :len(w)] = [KAPPA[c] for c in w]
        return k


def advance(x, y, psi, kappa, length_m, radius_m):
    """The pose after a segment: exact arc or line (arrays broadcast together).

    Parameters
    ----------
    x, y, psi : array_like
        Start pose (m, m, rad).
    kappa : array_like
        -1, 0 or +1 (L, S, R).
    length_m : array_like
        Signed length (m): + forwards, - backwards.
    radius_m : array_like
        The arc's radius (m); unused on straights.
    """
    kappa = np.asarray(kappa, dtype=float)
    turning = kappa != 0.0
    dpsi = np.where(turning, kappa * length_m / radius_m, 0.0)
    psi1 = psi + dpsi
    # The arc's chord, (R/k)(sin psi1 - sin psi), written with the half-angle so that it is
    # exact for small dpsi and equals the straight line at dpsi = 0.
    half = 0.5 * dpsi
    sinc = np.where(np.abs(half) > 1e-8, np.sin(half) / np.where(half == 0.0, 1.0, half), 1.0 - half ** 2 / 6.0)
    chord = length_m * sinc
    mid = psi + half
    return x + chord * np.cos(mid), y + chord * np.sin(mid), psi1


def integrate_words(start: np.ndarray, kappa: np.ndarray, lengths_m: np.ndarray, radius_m: np.ndarray) -> np.ndarray:
    """End poses (..., 3) of words from their starts (..., 3), segment by segment in closed form.

    ``kappa`` and ``lengths_m`` are (..., MAX_SEGMENTS), ``radius_m`` (...); all broadcast together.
    """
    x, y, psi = start[..., 0], start[..., 1], start[..., 2]
    for j in range(MAX_SEGMENTS):
        x, y, psi = advance(x, y, psi, kappa[..., j], lengths_m[..., j], radius_m)
    return np.stack(np.broadcast_arrays(x, y, psi), axis=-1)


def end_poses(start: np.ndarray, candidates: WordSet) -> np.ndarray:
    """(W, N, 3) end pose of every candidate from the (N, 3) starts."""
    return integrate_words(start[None], candidates.kappa[:, None, :], np.nan_to_num(candidates.lengths_m),
                           candidates.radius_m[:, None])


def word_time_s(lengths_m: np.ndarray, v_forward_m_s: float, v_reverse_m_s: float) -> np.ndarray:
    """Time (s) of signed segment lengths (..., MAX_SEGMENTS): forwards at v_forward, backwards at v_reverse.

    Without reversing (``v_reverse_m_s == 0``) a word with a backward segment takes forever.
    """
    # Segment by segment rather than np.sum over the short last axis: the same sums, faster.
    pos = np.maximum(lengths_m, 0.0)
    neg = pos - lengths_m
    fwd, rev = pos[..., 0].copy(), neg[..., 0].copy()
    for j in range(1, lengths_m.shape[-1]):
        fwd += pos[..., j]
        rev += neg[..., j]
    if v_reverse_m_s > 0.0:
        return fwd / v_forward_m_s + rev / v_reverse_m_s
    return np.where(rev > ZERO_LENGTH_M, np.inf, fwd / v_forward_m_s)


@dataclass(frozen=True)
class Fastest:
    """The fastest candidate for each of N pose pairs.

    Attributes
    ----------
    time_s : (N,) ndarray
        Its time (s); ``inf`` where no candidate reaches the goal.
    word : (N,) ndarray of str
    lengths_m : (N, MAX_SEGMENTS) ndarray
        Signed segment lengths (m).
    radius_m : (N,) ndarray

    By direction class (:func:`fastest` with ``by_ends``) each has a leading axis of 4.
    """

    time_s: np.ndarray
    word: np.ndarray
    lengths_m: np.ndarray
    radius_m: np.ndarray


def directions(lengths_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First and last direction (+1 / -1) of words and their cusps, ignoring segments of zero length.

    ``lengths_m`` is (..., MAX_SEGMENTS); a word of no length counts as forwards.
    """
    moving = np.abs(lengths_m) > ZERO_LENGTH_M
    back = lengths_m < 0.0
    shape = lengths_m.shape[:-1]
    seen, first_back, last_back = (np.zeros(shape, dtype=bool) for _ in range(3))
    cusps = np.zeros(shape, dtype=np.int8)
    for j in range(lengths_m.shape[-1]):
        m, bj = moving[..., j], back[..., j]
        cusps += m & seen & (bj != last_back)
        first_back |= m & ~seen & bj
        last_back = np.where(m, bj, last_back)
        seen |= m
    first, last = np.where(first_back, -1, 1), np.where(last_back, -1, 1)
    return first, last, cusps.astype(int)


def _verified_best(start: np.ndarray, goal: np.ndarray, candidates: WordSet, L: np.ndarray,
                   t: np.ndarray) -> np.ndarray:
    """Index of the fastest candidate per pair that ends on its goal; rejected ones become inf in ``t``."""
    cols = np.arange(L.shape[1])
    kappa = candidates.kappa
    todo = cols
    best = np.argmin(t, axis=0)
    while len(todo):
        b = best[todo]
        end = integrate_words(start[todo], kappa[b], L[b, todo], candidates.radius_m[b])
        miss = np.maximum(np.hypot(end[:, 0] - goal[todo, 0], end[:, 1] - goal[todo, 1]),
                          np.abs(ssa(end[:, 2] - goal[todo, 2])))
        bad = ~(miss <= END_TOL) & np.isfinite(t[b, todo])
        t[b[bad], todo[bad]] = np.inf
        todo = todo[bad]
        best[todo] = np.argmin(t[:, todo], axis=0)
    return best


def fastest(start: np.ndarray, goal: np.ndarray, candidates: WordSet, v_forward_m_s: float,
            v_reverse_m_s: float, cusp_s: float = 0.0, by_ends: bool = False) -> Fastest:
    """The fastest candidate that ends on the goal, for each pose pair.

    Parameters
    ----------
    start, goal : (N, 3) ndarray
        Poses (x, y, psi) in m, m, rad.
    candidates : WordSet
    v_forward_m_s, v_reverse_m_s : float
        Speeds; ``v_reverse_m_s = 0`` rules out backward segments.
    cusp_s : float
        Time charged for each cusp within a word (s).
    by_ends : bool
        Give the fastest of each of the four classes of (first, last) direction instead:
        class ``2 (first < 0) + (last < 0)``, so (+, +), (+, -), (-, +), (-, -).

    Returns
    -------
    Fastest
        Arrays over the pairs, (N,), or (4, N) by class. ``time_s`` includes the cusp charge.
        No candidate whose end misses the goal by more than :data:`END_TOL` (in position,
        m, or heading, rad) is ever chosen. The check integrates the fastest candidate of
        each pair and, where it misses, rejects it and takes the next fastest, until every
        choice ends on its goal: the same answer as checking every candidate first, at the
        cost of one integration per pair.
    """
    L = candidates.lengths_m
    nan = np.isnan(L)
    invalid = nan[..., 0].copy()
    for j in range(1, L.shape[-1]):
        invalid |= nan[..., j]
    L = np.where(nan, 0.0, L)
    t = word_time_s(L, v_forward_m_s, v_reverse_m_s)
    first, last, cusps = directions(L)
    if cusp_s:
        t = t + cusp_s * cusps
    t[invalid] = np.inf
    cols = np.arange(L.shape[1])
    words = np.asarray(candidates.words)
    if not by_ends:
        best = _verified_best(start, goal, candidates, L, t)
        return Fastest(t[best, cols], words[best], L[best, cols], candidates.radius_m[best])
    cls = 2 * (first < 0) + (last < 0)
    picks = []
    for c in range(4):
        tc = np.where(cls == c, t, np.inf)
        picks.append((tc, _verified_best(start, goal, candidates, L, tc)))
    return Fastest(np.stack([tc[b, cols] for tc, b in picks]), np.stack([words[b] for _, b in picks]),
                   np.stack([L[b, cols] for _, b in picks]), np.stack([candidates.radius_m[b] for _, b in picks]))


def as_poses(poses) -> np.ndarray:
    """(N, 3) float array of poses from one pose (3,) or many."""
    p = np.asarray(poses, dtype=float)
    return p.reshape(-1, 3)
