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
:func:`fastest` integrates every candidate to its end pose in closed form, rejects any that
misses the goal, and keeps the fastest.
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


def end_poses(start: np.ndarray, candidates: WordSet) -> np.ndarray:
    """(W, N, 3) end pose of every candidate from the (N, 3) starts, integrated segment by segment."""
    L = np.nan_to_num(candidates.lengths_m)
    k = candidates.kappa[:, None, :]
    r = candidates.radius_m[:, None]
    x, y, psi = (np.broadcast_to(start[None, :, i], L.shape[:2]) for i in range(3))
    for j in range(MAX_SEGMENTS):
        x, y, psi = advance(x, y, psi, k[..., j], L[..., j], r)
    return np.stack([x, y, psi], axis=-1)


def word_time_s(lengths_m: np.ndarray, v_forward_m_s: float, v_reverse_m_s: float) -> np.ndarray:
    """Time (s) of signed segment lengths (..., MAX_SEGMENTS): forwards at v_forward, backwards at v_reverse.

    Without reversing (``v_reverse_m_s == 0``) a word with a backward segment takes forever.
    """
    fwd = np.sum(np.clip(lengths_m, 0.0, None), axis=-1)
    rev = np.sum(np.clip(-lengths_m, 0.0, None), axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_rev = np.where(rev > ZERO_LENGTH_M, rev / v_reverse_m_s if v_reverse_m_s > 0 else np.inf, 0.0)
    return fwd / v_forward_m_s + t_rev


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
    """

    time_s: np.ndarray
    word: np.ndarray
    lengths_m: np.ndarray
    radius_m: np.ndarray


def fastest(start: np.ndarray, goal: np.ndarray, candidates: WordSet, v_forward_m_s: float,
            v_reverse_m_s: float) -> Fastest:
    """The fastest candidate that ends on the goal, for each pose pair.

    Parameters
    ----------
    start, goal : (N, 3) ndarray
        Poses (x, y, psi) in m, m, rad.
    candidates : WordSet
    v_forward_m_s, v_reverse_m_s : float
        Speeds; ``v_reverse_m_s = 0`` rules out backward segments.

    Returns
    -------
    Fastest
        Every candidate is integrated to its end, and one missing the goal by more than
        :data:`END_TOL` (in position, m, or heading, rad) is rejected.
    """
    L = candidates.lengths_m
    end = end_poses(start, candidates)
    miss = np.maximum(np.hypot(end[..., 0] - goal[None, :, 0], end[..., 1] - goal[None, :, 1]),
                      np.abs(ssa(end[..., 2] - goal[None, :, 2])))
    t = word_time_s(np.nan_to_num(L), v_forward_m_s, v_reverse_m_s)
    t = np.where(np.isnan(L).any(axis=-1) | ~(miss <= END_TOL), np.inf, t)
    best = np.argmin(t, axis=0)
    cols = np.arange(L.shape[1])
    return Fastest(t[best, cols], np.asarray(candidates.words)[best], np.nan_to_num(L[best, cols]),
                   candidates.radius_m[best])


def as_poses(poses) -> np.ndarray:
    """(N, 3) float array of poses from one pose (3,) or many."""
    p = np.asarray(poses, dtype=float)
    return p.reshape(-1, 3)
