"""Everything tuning needs of a rig: encoder and sampling, plant, controller, limits, spread, speed.

:class:`RigSetup` gathers what ``lae-tune tune``, ``evaluate`` and ``compare`` take from the rig
(docs/tuning.md, "The rig setup"): the :class:`lae_jax.params.EncoderSpec`, the
:class:`lae_jax.plant.effects.RigModel` and its static :class:`lae_jax.plant.axis.RigOptions`, the
controller gains (with ``u_max`` and the rig's own Ka) and :class:`lae_jax.control.law.ControllerLaw`,
the loop limits, the relative plant spread of the draws and the profile family's peak speed.

* :func:`paper_setup`: the embedded default (the paper's encoder, the paper-like rig, PI 60/2000
  with the paper's Ka = 25, the limits of :data:`lae_jax.control.scores.LIMITS`, the plant ranges
  of :data:`lae_jax.plant.draws.PLANT_RANGES`, peak speed 0.1 m/s); it reproduces the numbers
  the tuning used before the setup existed.
* :func:`rig_setup`: from a checked model file (schema version 3, docs/rig_model.md); a missing
  or inconsistent entry is a ValueError naming the key.
"""
from __future__ import annotations

from typing import NamedTuple

from lae_jax.constants import PAPER_KA, PAPER_TS
from lae_jax.control.law import PAPER_LAW, ControllerLaw, PDPosition, PIVelocity
from lae_jax.control.scores import LIMITS, RIPPLE_WINDOW
from lae_jax.params import EncoderSpec, encoder_spec
from lae_jax.plant.axis import RigOptions
from lae_jax.plant.effects import RigModel

#: Peak speed of the paper's profile family (``lae_jax.profiles.random_family``), m/s.
PAPER_VMAX = 0.1
#: Upper bound of the searched LAE bandwidth at the paper's Ts; it scales as 1/Ts (0.32 of Nyquist).
PAPER_WB_MAX_HZ = 400.0
#: The paper loop's ripple limit as a fraction of its u_max (0.5 V of 10 V).
PAPER_RIPPLE_FRACTION = 0.05
#: Relative plant spread of a model file without ``[tuning] spread``.
DEFAULT_SPREAD = 0.2


class RigSetup(NamedTuple):
    """What tuning needs of a rig (build with :func:`paper_setup` or :func:`rig_setup`).

    Parameters
    ----------
    name : str
        Where it came from (``"paper"`` or the model file's name).
    spec : EncoderSpec
        Encoder, capture clock, sampling period and sub-steps.
    rig : RigModel
        Nominal plant, every fitted effect included.
    options : RigOptions
        Static plant and count choices.
    controller : PIVelocity or PDPosition
        The rig's controller gains with ``u_max``; its ``Ka`` is the rig's own (the baseline).
    law : ControllerLaw
        Velocity fed back and Ka convention.
    ripple_window_s : float
        Moving-average window of the ripple of ``u``, a whole number of sampling periods, s.
    ripple_fraction : float
        Ripple limit as a fraction of ``u_max`` (RMS).
    saturation_fraction : float
        Largest share of samples at ``u_max``.
    gain_margin_db, phase_margin_deg : float
        Smallest linearised margins.
    spread : float or None
        Relative spread of the plant draws; None: the paper's ranges
        (:data:`lae_jax.plant.draws.PLANT_RANGES`).
    vmax : float
        Peak speed of the profile family, m/s (the calibration profile's amplitude is 0.4 vmax).
    wb_max_hz : float
        Upper bound of the searched LAE bandwidth, Hz (below the Nyquist frequency).
    clock_source : str
        ``"model file"``, ``"paper"`` or the stated default (``"default: Ts/1000"``).
    """

    name: str
    spec: EncoderSpec
    rig: RigModel
    options: RigOptions
    controller: object
    law: ControllerLaw
    ripple_window_s: float
    ripple_fraction: float
    saturation_fraction: float
    gain_margin_db: float
    phase_margin_deg: float
    spread: object
    vmax: float
    wb_max_hz: float
    clock_source: str

    @property
    def u_max(self) -> float:
        """The controller's saturation."""
        return float(self.controller.u_max)

    @property
    def ripple_window(self) -> int:
        """The ripple window in samples."""
        return int(round(self.ripple_window_s / self.spec.Ts))

    @property
    def limits(self) -> dict:
        """The limits in the form of :data:`lae_jax.control.scores.LIMITS` (ripple in units of u)."""
        return {"ripple_rms_v": self.ripple_fraction * self.u_max, "saturation_fraction": self.saturation_fraction,
                "gain_margin_db": self.gain_margin_db, "phase_margin_deg": self.phase_margin_deg}

    @property
    def ka_scale(self) -> float:
        """Mass over force constant relative to the paper rig's: the Ka search range scales with it."""
        from lae_jax.plant import rig as paper

        return (float(self.rig.mass) / float(self.rig.force_constant)) / (paper.MASS / paper.FORCE_CONSTANT)

    def describe(self) -> dict:
        """Plain-number summary for ``report.json``.

        Returns
        -------
        dict
        """
        ctrl = {"kind": "pd_position" if isinstance(self.controller, PDPosition) else "pi_velocity",
                **{k: float(v) for k, v in self.controller._asdict().items()},
                "velocity": self.law.velocity, "ka": self.law.ka}
        return {"name": self.name, "resolution": self.spec.resolution, "Ts": self.spec.Ts,
                "clock_period": self.spec.clock_period, "clock_source": self.clock_source,
                "substeps": self.spec.substeps, "controller": ctrl, "options": self.options._asdict(),
                "ripple_window_s": self.ripple_window_s, "ripple_window_samples": self.ripple_window,
                "ripple_fraction": self.ripple_fraction, "limits": self.limits,
                "spread": "paper ranges (lae_jax.plant.draws.PLANT_RANGES)" if self.spread is None else self.spread,
                "vmax": self.vmax, "wb_max_hz": self.wb_max_hz}


def paper_setup(spec: EncoderSpec | None = None, controller=None, law: ControllerLaw | None = None,
                spread: float | None = None) -> RigSetup:
    """The embedded default: the paper's encoder and loop on the paper-like rig.

    Parameters
    ----------
    spec : EncoderSpec, optional
        Another encoder and sampling on the same rig (default: the paper's); the ripple window
        stays 6 samples and the bandwidth bound scales as 1/Ts.
    controller : PIVelocity or PDPosition, optional
        Other controller gains (default: PI 60/2000, Ka = 25, u_max = 10 V).
    law : ControllerLaw, optional
        Default: the paper loop's (M/T velocity, ``Ka (a_r - a_e)``).
    spread : float, optional
        Relative plant spread (default: the paper's ranges).

    Returns
    -------
    RigSetup
    """
    from lae_jax.plant.rig import paper_controller, paper_rig

    spec = spec or encoder_spec()
    return RigSetup(
        name="paper", spec=spec, rig=paper_rig(), options=RigOptions(),
        controller=controller if controller is not None else paper_controller(Ka=PAPER_KA),
        law=law or PAPER_LAW, ripple_window_s=RIPPLE_WINDOW * spec.Ts,
        ripple_fraction=LIMITS["ripple_rms_v"] / 10.0, saturation_fraction=LIMITS["saturation_fraction"],
        gain_margin_db=LIMITS["gain_margin_db"], phase_margin_deg=LIMITS["phase_margin_deg"], spread=spread,
        vmax=PAPER_VMAX, wb_max_hz=PAPER_WB_MAX_HZ * (PAPER_TS / spec.Ts), clock_source="paper",
    )


def rig_setup(model: dict, name: str = "model", spread: float | None = None) -> RigSetup:
    """The setup a checked model file describes.

    Parameters
    ----------
    model : dict
        Output of :func:`lae_jax.io.model_file.read_model` or ``check_model``.
    name : str
        Used in messages.
    spread : float, optional
        Overrides ``[tuning] spread``.

    Returns
    -------
    RigSetup

    Raises
    ------
    ValueError
        Naming the key: no ``[controller]``; Ts not a whole number of clock ticks; a sub-step not
        a whole number of ticks; a ripple window not a whole number of periods; a bandwidth bound
        at or beyond the Nyquist frequency; a fraction or spread outside its range.
    """
    from lae_jax.io import model_file as mf

    for section, key in (("encoder", "resolution"), ("sampling", "Ts")):
        if key not in model.get(section, {}):
            raise ValueError(f"{name}: [{section}] is missing {key!r}, which tuning needs")
    if "controller" not in model:
        raise ValueError(f"{name}: [controller] is missing: tuning needs the rig's controller (kind, gains, u_max)")
    enc, sampling, tuning = model["encoder"], model["sampling"], model.get("tuning", {})
    Ts, resolution = float(sampling["Ts"]), float(enc["resolution"])
    clock, source, substeps = mf.clock_and_substeps(model, name)
    spec = encoder_spec(resolution, Ts, clock, int(substeps))
    window = float(tuning.get("ripple_window_s", RIPPLE_WINDOW * Ts))
    if not mf.is_whole(window / Ts) or round(window / Ts) < 2:
        raise ValueError(f"{name}: [tuning] ripple_window_s = {window!r} s must be a whole number (>= 2) of "
                         f"sampling periods (Ts = {Ts!r} s)")
    wb_max = float(tuning.get("wb_max_hz", PAPER_WB_MAX_HZ * (PAPER_TS / Ts)))
    nyquist = 0.5 / Ts
    if not 5.0 < wb_max < nyquist:
        raise ValueError(f"{name}: [tuning] wb_max_hz = {wb_max!r} Hz must lie above the 5 Hz lower bound and "
                         f"below the rig's Nyquist frequency 1/(2 Ts) = {nyquist!r} Hz (aliasing)")
    fractions = {"ripple_fraction": PAPER_RIPPLE_FRACTION, "saturation_fraction": LIMITS["saturation_fraction"]}
    values = {k: float(tuning.get(k, d)) for k, d in fractions.items()}
    for key, val in values.items():
        if not 0.0 <= val <= 1.0 or (key == "ripple_fraction" and val == 0.0):
            raise ValueError(f"{name}: [tuning] {key} must be a fraction in (0, 1], got {val!r}")
    spread = float(tuning.get("spread", DEFAULT_SPREAD)) if spread is None else spread
    if isinstance(spread, bool) or not 0.0 < float(spread) < 1.0:
        raise ValueError(f"{name}: [tuning] spread (relative plant spread) must lie in (0, 1), got {spread!r}")
    gains, law = mf.controller(model)
    if law.velocity_filter_hz:
        raise ValueError(f"{name}: [controller] velocity_filter_hz = {law.velocity_filter_hz!r} Hz: tuning's loop "
                         "feeds back the unfiltered difference only (the diagnosis reads the key)")
    if not float(gains.u_max) < float("inf"):
        raise ValueError(f"{name}: [controller] u_max must be finite: the ripple limit is a fraction of it")
    return RigSetup(
        name=name, spec=spec, rig=mf.rig_model(model, name), options=mf.rig_options(model), controller=gains,
        law=law, ripple_window_s=window, ripple_fraction=values["ripple_fraction"],
        saturation_fraction=values["saturation_fraction"],
        gain_margin_db=float(tuning.get("gain_margin_db", LIMITS["gain_margin_db"])),
        phase_margin_deg=float(tuning.get("phase_margin_deg", LIMITS["phase_margin_deg"])),
        spread=float(spread), vmax=float(tuning.get("vmax", PAPER_VMAX)), wb_max_hz=wb_max, clock_source=source,
    )


def read_setup(path, spread: float | None = None) -> RigSetup:
    """Read a model file and build its setup (:func:`rig_setup`).

    Parameters
    ----------
    path : str or Path
        A ``.toml`` model file.
    spread : float, optional
        Overrides ``[tuning] spread``.

    Returns
    -------
    RigSetup
    """
    from pathlib import Path

    from lae_jax.io.model_file import read_model

    return rig_setup(read_model(path), Path(path).name, spread)


def with_spread(setup: RigSetup, spread: float | None) -> RigSetup:
    """``setup`` with another relative plant spread (None: unchanged).

    Parameters
    ----------
    setup : RigSetup
    spread : float or None
        In (0, 1).

    Returns
    -------
    RigSetup
    """
    if spread is None:
        return setup
    if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not 0.0 < spread < 1.0:
        raise ValueError(f"spread (relative plant spread) must lie in (0, 1), got {spread!r}")
    return setup._replace(spread=float(spread))


def controller_kind(controller) -> str:
    """``"pd_position"`` or ``"pi_velocity"``.

    Parameters
    ----------
    controller : PIVelocity or PDPosition

    Returns
    -------
    str
    """
    if isinstance(controller, PDPosition):
        return "pd_position"
    if isinstance(controller, PIVelocity):
        return "pi_velocity"
    raise ValueError(f"controller must be PIVelocity or PDPosition, got {type(controller).__name__}")
