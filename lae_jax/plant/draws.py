"""Random perturbations of a rig: a batch of :class:`lae_jax.plant.effects.RigModel` draws.

The closed-loop tuning and evaluation score gains over plants drawn around the paper-like rig:
mass, Coulomb and viscous friction, the break-away ratio Fs/Fc and the back-EMF are drawn
uniformly within :data:`PLANT_RANGES` (multiplicative), every other value is the nominal one, and
each draw gets a random encoder phase in ``[0, R)``.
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


def draw_plants(key, n: int, spec: EncoderSpec, nominal: RigModel | None = None) -> PlantDraws:
    """Perturb the nominal plant within :data:`PLANT_RANGES` and draw encoder phases.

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

    Returns
    -------
    PlantDraws
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (plant draws) must be an integer >= 1, got {n!r}")
    if nominal is None:
        from lae_jax.plant.rig import paper_rig

        nominal = paper_rig()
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
