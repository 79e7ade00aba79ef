"""Test scenarios of the paper's §4: fin angle command profiles and ship speed.

Each scenario yields the command at every base tick, the ship speed, the initial fin angle
and what the metrics should look at (the step, the last sine period, the flaps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

DEG = math.pi / 180.0
G = 9.81


@dataclass(frozen=True)
class Step:
    """One step of the command: at ``t_s`` from ``from_deg`` to ``to_deg``."""

    t_s: float
    from_deg: float
    to_deg: float


@dataclass(frozen=True)
class Scenario:
    name: str
    kind: str  # "step" | "sine" | "flapping" | "irregular"
    duration_s: float
    speed_kn: float
    initial_deg: float
    description: str
    steps: tuple[Step, ...] = ()
    period_s: float = 0.0
    amplitude_deg: float = 0.0
    seed_offset: int = 0
    params: dict[str, float] = field(default_factory=dict)

    def command_rad(self, t: np.ndarray, seed: int = 0) -> np.ndarray:
        """Fin angle command [rad] at times ``t`` [s]."""
        if self.kind in ("step", "flapping"):
            cmd = np.full_like(t, self.initial_deg * DEG)
            for st in self.steps:
                cmd[t >= st.t_s] = st.to_deg * DEG
            return cmd
        if self.kind == "sine":
            return self.amplitude_deg * DEG * np.sin(2.0 * math.pi * t / self.period_s)
        if self.kind == "irregular":
            return irregular_command_rad(t, self.speed_kn, seed + self.seed_offset, **self.params)
        raise ValueError(f"unknown scenario kind {self.kind!r}")


def ittc_spectrum(omega: np.ndarray, hs_m: float, t1_s: float) -> np.ndarray:
    """ITTC two-parameter wave spectrum S(ω) = A/ω⁵·exp(−B/ω⁴) [m²·s/rad].

    A = 173 H_s²/T₁⁴, B = 691/T₁⁴ with H_s the significant wave height and T₁ the mean period.
    """
    a = 173.0 * hs_m**2 / t1_s**4
    b = 691.0 / t1_s**4
    return a / omega**5 * np.exp(-b / omega**4)


def irregular_command_rad(
    t: np.ndarray,
    speed_kn: float,
    seed: int,
    hs_m: float = 4.0,
    t1_s: float = 9.0,
    heading_deg: float = 135.0,
    rms_deg: float = 12.0,
    clip_deg: float = 43.0,
    components: int = 120,
) -> np.ndarray:
    """A seeded irregular fin command: the ITTC spectrum at the encounter frequency
    ω_e = ω − ω²·V·cos(χ)/g (χ = 0 following seas), random phases, scaled to ``rms_deg``
    and clipped to ±``clip_deg``."""
    rng = np.random.default_rng(seed)
    omega = np.linspace(0.25, 2.0, components)
    d_omega = omega[1] - omega[0]
    amp = np.sqrt(2.0 * ittc_spectrum(omega, hs_m, t1_s) * d_omega)
    v = speed_kn * 1852.0 / 3600.0
    omega_e = np.abs(omega - omega**2 * v * math.cos(math.radians(heading_deg)) / G)
    phase = rng.uniform(0.0, 2.0 * math.pi, components)
    # Evaluate on a coarse grid and interpolate: the signal has no content above ~1 Hz.
    t_coarse = np.arange(t[0], t[-1] + 0.05, 0.02)
    wave = (amp[None, :] * np.cos(omega_e[None, :] * t_coarse[:, None] + phase[None, :])).sum(1)
    wave *= rms_deg / max(float(np.sqrt(np.mean(wave**2))), 1e-12)
    cmd = np.interp(t, t_coarse, np.clip(wave, -clip_deg, clip_deg))
    return cmd * DEG


def _flaps(t0: float, hold_s: float, cycles: int, amp_deg: float) -> tuple[Step, ...]:
    steps, level = [], -amp_deg
    for i in range(2 * cycles):
        steps.append(Step(t0 + i * hold_s, level, -level))
        level = -level
    return tuple(steps)


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "step-0-40",
            "step",
            2.6,
            18.0,
            0.0,
            "step 0 → 40° at 18 kn (paper Fig. 5, Table 2)",
            steps=(Step(0.1, 0.0, 40.0),),
        ),
        Scenario(
            "step-m43-43",
            "step",
            3.1,
            0.0,
            -43.0,
            "step −43 → +43° at zero speed (the zero-speed flap as a step, Table 2)",
            steps=(Step(0.1, -43.0, 43.0),),
        ),
        Scenario(
            "sine-26-9s",
            "sine",
            27.0,
            18.0,
            0.0,
            "sine 26°, period 9 s (ship's roll resonance) at 18 kn, metrics on the 3rd period",
            period_s=9.0,
            amplitude_deg=26.0,
        ),
        Scenario(
            "irregular",
            "irregular",
            60.0,
            18.0,
            0.0,
            "ITTC irregular sea (H_s 4 m, T₁ 9 s, bow quartering) at 18 kn, RMS 12°",
            params={"hs_m": 4.0, "t1_s": 9.0, "heading_deg": 135.0, "rms_deg": 12.0},
        ),
        Scenario(
            "zero-speed",
            "flapping",
            12.1,
            0.0,
            -43.0,
            "zero-speed flapping −43 ↔ +43°, 2 s per flap, 3 cycles, ship at rest",
            steps=_flaps(0.1, 2.0, 3, 43.0),
        ),
        Scenario(
            "park",
            "step",
            3.1,
            18.0,
            30.0,
            "park: from 30° to the streamline 0° at 18 kn and hold",
            steps=(Step(0.1, 30.0, 0.0),),
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r} (available: {', '.join(SCENARIOS)})") from None
