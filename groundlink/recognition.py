"""The recognition chain from position estimates onward, pure (paper Sections 3.2-6.4).

positions (+ optional smoothed states and covariances) -> moving-window fit / significance classifier
-> per-sample driving modes 0-8 -> mode string -> behaviour rules -> behaviours raised per sample.
No smoothing here: the caller passes smoothed estimates (groundlink.maths.smoothing).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundlink.behaviours import Kinematics, Library, Raised, evaluate, load_library
from groundlink.maths.matching import mode_string
from groundlink.maths.modes import classify, sample_kinematics
from groundlink.profile import Profile, load_profile


@dataclass(frozen=True)
class Recognition:
    """One track's result.

    Attributes:
        modes: (K,) int8 modes 0-8; -1 where the profile gives none (the paper's first N - 1 samples).
        symbols: the K-character mode string ('.' for -1).
        raised: K lists of groundlink.behaviours.Raised (name, level, evidence), mostly empty.
    """

    modes: np.ndarray
    symbols: str
    raised: list[list[Raised]]


def recognise(
    t_s: np.ndarray,
    xy: np.ndarray,
    profile: Profile | str | Path = "default",
    behaviours: Library | str | Path = "default",
    states: np.ndarray | None = None,
    covs: np.ndarray | None = None,
) -> Recognition:
    """Modes and behaviours of one track.

    Args:
        t_s: (K,) strictly increasing times, s (2 Hz nominal).
        xy: (K, 2) position estimates, ENU m.
        profile: a Profile, or a profile name (``paper``, ``default``) or TOML path.
        behaviours: a Library, or a library name (``paper``, ``default``) or TOML path.
        states: optional (K, 6) smoothed states [x, vx, ax, y, vy, ay]; velocities for the features and the
            significance classifier come from them (else from the cubic window fit of the positions).
        covs: optional (K, 6, 6) their covariances (significance classifier).
    Returns:
        :class:`Recognition`.
    Raises:
        ValueError (or groundlink.toml_lines.ConfigError) naming the bad input.
    """
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    lib = behaviours if isinstance(behaviours, Library) else load_library(behaviours)
    t = np.asarray(t_s, float)
    p = np.asarray(xy, float)
    modes = classify(t, p, prof, states, covs)
    if states is not None:
        vel = np.asarray(states, float)[:, [1, 4]]
    else:
        vel, _ = sample_kinematics(t, p, prof.window.samples, prof.window.virtual_factor)
    raised = evaluate(lib, modes, Kinematics(t, p, vel))
    return Recognition(modes=modes, symbols=mode_string(modes), raised=raised)
