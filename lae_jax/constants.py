"""Every number taken from the paper (Lee & Song 2001, IEEE/ASME Trans. Mechatronics 6(1):58-64).

The encoder, sampling and capture clock of Sec. II-A, the combined estimator's thresholds of
Sec. III-B, the LAE bandwidth of Figs. 12-13 and the controller of Fig. 15.  The paper-like rig's
own values (mass, friction, ...) are chosen, not published: they live with their reasons in
:mod:`lae_jax.plant.rig`.
"""

#: 0.5 um per count (quadrature x4 folded in), Ts = 400 us, 1 us auxiliary clock (Sec. II-A).
PAPER_RESOLUTION = 0.5e-6
PAPER_TS = 400e-6
PAPER_CLOCK_PERIOD = 1e-6
#: Sub-steps per sampling period used to integrate the motion and find edges (40 us each).
PAPER_SUBSTEPS = 10
#: Combined-estimator thresholds (Sec. III-B).
PAPER_VMIN = 0.0012
PAPER_C = 0.05
#: LAE bandwidth and damping (Figs. 12, 13).
PAPER_WB_HZ = 50.0
PAPER_ZETA = 0.707
#: PI velocity loop with acceleration feedback of Fig. 15: Kp = 60 V s/m, Ki = 2000 V/m, Ka = 25 V s^2/m.
PAPER_KP, PAPER_KI, PAPER_KA = 60.0, 2000.0, 25.0
#: PWM amplifier bandwidth in Hz (Sec. II-A).
PAPER_AMPLIFIER_HZ = 2500.0
