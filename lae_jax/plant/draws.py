"""Random perturbations of a rig: a batch of :class:`lae_jax.plant.effects.RigModel` draws.

The closed-loop tuning and evaluation score gains over plants drawn around the paper-like rig:
mass, Coulomb and viscous friction, the break-away ratio Fs/Fc and the back-EMF are drawn
uniformly within :data:`PLANT_RANGES` (multiplicative), every other value is the nominal one, and
each draw gets a random encoder phase in ``[0, R)``.

With a relative ``spread`` s (a rig's own setup, :mod:`lae_jax.rig_setup`) every nominal strength
is drawn instead, independently and uniformly in ``[1 - s, 1 + s]`` times its nominal value
(:data:`SPREAD_FIELDS`: mass, force constant, viscous, Coulomb, offset, back-EMF, amplifier
bandwidth, input delay, the Stribeck hump above Coulomb and its velocity, the cogging and
encoder-cyclic amplitudes, the input disturbance's bias and amplitude, the LuGre bristles); an
absent effect (strength zero) stays absent, and periods, frequencies and phases stay nominal
(they are geometry, not uncertainty).
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lae_jax.params import EncoderSpec
from lae_jax.plant.effects import RigModel, Stribeck

#: Multiplicative ranges of the plant draws (uniform), and the ratio Fs/Fc.
PLANT_RANGES = {
    "mass": (0.8, 1.2),
    "coulomb": (0.5, 1.5),
    "static_ratio": (1.1, 1.5),
    "viscous": (0.5, 1.5),
    "back_emf": (0.9, 1.1),
}


class PlantDraws(NamedTuple):
    """A batch of perturbed plants (leaves of shape [D]) and encoder phases.

    Attributes
    ----------
    plants : lae_jax.plant.effects.RigModel
        Plant parameters, one draw per index (every leaf ``[D]``, so ``vmap`` maps them all).
    offsets : array [D]
        Encoder phases in metres.
    """

    plants: RigModel
    offsets: object


#: What a relative spread perturbs: ``(field, sub-field or None)`` of :class:`RigModel`
#: (``("stribeck", "static")`` is the hump above the drawn Coulomb level).
SPREAD_FIELDS = (
    ("mass", None), ("force_constant", None), ("viscous", None), ("coulomb", None), ("offset", None),
    ("back_emf", None), ("amplifier_hz", None), ("input_delay", None), ("stribeck", "static"),
    ("stribeck", "velocity"), ("cogging", "amplitude"), ("encoder_cyclic", "amplitude"),
    ("input_disturbance", "bias"), ("input_disturbance", "amplitude"), ("lugre", "sigma0"), ("lugre", "sigma1"),
)


def _spread_plants(key, n: int, nominal: RigModel, spread: float) -> RigModel:
    """Every strength of :data:`SPREAD_FIELDS` times an independent U(1 - spread, 1 + spread)."""
    keys = jax.random.split(key, len(SPREAD_FIELDS))
    factor = {f: jax.random.uniform(k, (n,), minval=1.0 - spread, maxval=1.0 + spread)
              for k, f in zip(keys, SPREAD_FIELDS)}
    plants = jax.tree_util.tree_map(lambda value: jnp.full((n,), value), nominal)
    out = {}
    for (field, sub), u in factor.items():
        if sub is None:
            out[field] = getattr(nominal, field) * u
    coulomb = out["coulomb"]
    hump = max(float(nominal.stribeck.static) - float(nominal.coulomb), 0.0)
    # Fs >= Fc is kept in every draw; a rig without a hump (static <= coulomb) keeps its nominal Fs
    static = coulomb + hump * factor[("stribeck", "static")] if float(nominal.stribeck.static) >= float(nominal.coulomb) \
        else plants.stribeck.static
    out["stribeck"] = Stribeck(static, nominal.stribeck.velocity * factor[("stribeck", "velocity")])
    for field in ("cogging", "encoder_cyclic", "input_disturbance", "lugre"):
        part = getattr(plants, field)
        out[field] = part._replace(**{sub: getattr(getattr(nominal, field), sub) * u
                                      for (f, sub), u in factor.items() if f == field})
    return plants._replace(**out)


def draw_plants(key, n: int, spec: EncoderSpec, nominal: RigModel | None = None,
                spread: float | None = None) -> PlantDraws:
    """Perturb the nominal plant within :data:`PLANT_RANGES` (or a relative spread) and draw encoder phases.

    Parameters
    ----------
    key : jax.Array
        PRNG key.
    n : int
        Number of draws, >= 1.
    spec : EncoderSpec
        Encoder (for the phase range [0, R)).
    nominal : RigModel, optional
        Plant to perturb (default: the paper-like rig).
    spread : float, optional
        Relative spread in (0, 1) of every strength of :data:`SPREAD_FIELDS` (see the module
        docstring); None (default): the ranges of :data:`PLANT_RANGES`.

    Returns
    -------
    PlantDraws
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (plant draws) must be an integer >= 1, got {n!r}")
    if nominal is None:
        from lae_jax.plant.rig import paper_rig

        nominal = paper_rig()
    if spread is not None:
        if isinstance(spread, bool) or not isinstance(spread, (int, float)) or not 0.0 < spread < 1.0:
            raise ValueError(f"spread (relative plant spread) must be a number in (0, 1), got {spread!r}")
        k_plant, k_phase = jax.random.split(key)
        return PlantDraws(_spread_plants(k_plant, n, nominal, float(spread)),
                          jax.random.uniform(k_phase, (n,), maxval=spec.resolution))
    keys = jax.random.split(key, len(PLANT_RANGES) + 1)
    u = {name: jax.random.uniform(k, (n,), minval=lo, maxval=hi) for k, (name, (lo, hi)) in zip(keys, PLANT_RANGES.items())}
    full = lambda value: jnp.full((n,), value)  # noqa: E731
    coulomb = nominal.coulomb * u["coulomb"]
    plants = jax.tree_util.tree_map(full, nominal)._replace(
        mass=nominal.mass * u["mass"], viscous=nominal.viscous * u["viscous"], coulomb=coulomb,
        stribeck=Stribeck(coulomb * u["static_ratio"], full(nominal.stribeck.velocity)),
        back_emf=nominal.back_emf * u["back_emf"],
    )
    return PlantDraws(plants, jax.random.uniform(keys[-1], (n,), maxval=spec.resolution))
