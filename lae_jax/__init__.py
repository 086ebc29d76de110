"""lae_jax: acceleration from optical encoders, as differentiable JAX kernels.

Implements S.-H. Lee and J.-B. Song, "Acceleration Estimator for Low-Velocity and
Low-Acceleration Regions Based on Encoder Position Data", IEEE/ASME Transactions on Mechatronics
6(1):58-64, 2001: the encoder with its capture unit, the synchronous M/T velocity, numerical
differentiation (ND), the low-acceleration estimator (LAE) and the combined estimator.

Data flows one way: profile -> encoder -> M/T velocity -> estimators -> metrics.
"""
from lae_jax.encoder.edges import find_edges, read_encoder, substep_times
from lae_jax.estimators.paper import combined, lae, nd
from lae_jax.estimators.gains import check_jury, lae_gains
from lae_jax.encoder.mt import mt_velocity
from lae_jax.params import EncoderSpec, LAEGains, SwitchParams, encoder_spec
from lae_jax.pipeline import EstimatorOptions, OpenLoopResult, open_loop, open_loop_batch
from lae_jax.encoder.quantizer import Quantizer
from lae_jax.encoder.readings import EncoderReadings, MTVelocity

__version__ = "0.1.0"

__all__ = [
    "EncoderReadings", "EncoderSpec", "EstimatorOptions", "LAEGains", "MTVelocity", "OpenLoopResult",
    "Quantizer", "SwitchParams", "check_jury", "combined", "encoder_spec", "find_edges", "lae",
    "lae_gains", "mt_velocity", "nd", "open_loop", "open_loop_batch", "read_encoder",
    "substep_times",
]
