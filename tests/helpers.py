"""Motions and the C-header runner shared by the tests."""
import shutil

import jax
import jax.numpy as jnp

from lae_jax import profiles
from lae_jax.encoder.edges import substep_times


def random_motion(seed: int, n_periods: int, spec, vmax: float = 0.1):
    """One profile of the default family on the sub-step grid."""
    t = substep_times(n_periods, spec)
    return profiles.random_profile(jax.random.PRNGKey(seed), t, vmax=vmax)


def sine_motion(freq_hz: float, n_periods: int, spec, amplitude: float = 0.04, x0: float = 0.0):
    """The paper's eq. (3) sine on the sub-step grid."""
    return profiles.sine(substep_times(n_periods, spec), amplitude=amplitude, freq_hz=freq_hz, x0=x0)


def ramp(speed: float, n_periods: int, spec, x0: float = 0.0):
    """Constant-velocity motion."""
    t = substep_times(n_periods, spec)
    return x0 + speed * t, jnp.full_like(t, speed)


#: The C compiler the header tests use (None: they are skipped).
CC = shutil.which("cc") or shutil.which("gcc")


def run_header(folder, header_writer, gains, table, driver: str, fields, float32: bool = False) -> dict:
    """Compile ``driver`` against the header ``header_writer(folder, gains)`` writes; run it over ``table``.

    ``table`` holds one row ``count has_edge edge_tick edge_count`` per sampling instant; the
    driver prints one row of ``fields`` per instant.  Compiled as C99 without FMA contraction,
    warnings as errors, in double or (``float32``) with ``LAE_FLOAT32``.
    """
    import subprocess

    import numpy as np

    header_writer(folder, gains)
    (folder / "drv.c").write_text(driver)
    exe = folder / ("drv32" if float32 else "drv64")
    flags = ["-DLAE_FLOAT32"] if float32 else []
    subprocess.run([CC, "-std=c99", "-O2", "-ffp-contract=off", "-pedantic", "-Wall", "-Wextra", "-Werror",
                    *flags, "-o", str(exe), str(folder / "drv.c"), "-lm"], check=True, capture_output=True)
    data = folder / "readings.txt"
    np.savetxt(data, table, fmt="%d", header=str(len(table)), comments="")
    out = np.loadtxt(subprocess.run([str(exe), str(data)], check=True, capture_output=True, text=True)
                     .stdout.splitlines())
    return dict(zip(fields, out.T))


#: The C driver's start: read the table, call ``lae_init`` on the first count, ``lae_step`` per row;
#: a test appends its ``printf`` of the fields and :data:`DRIVER_END`.
DRIVER_START = r"""
#include <stdio.h>
#include "lae_gains.h"

int main(int argc, char **argv)
{
    long k, n, count, has_edge, tick, edge_count;
    lae_state s;
    FILE *in = fopen(argv[argc - 1], "r");
    if (!in || fscanf(in, "%ld", &n) != 1) return 2;
    for (k = 0; k < n; k++) {
        lae_output o;
        if (fscanf(in, "%ld %ld %ld %ld", &count, &has_edge, &tick, &edge_count) != 4) return 3;
        if (k == 0) lae_init(&s, (int32_t)count);
        o = lae_step(&s, (int32_t)count, (int)has_edge, (int32_t)tick, (int32_t)edge_count);
"""
DRIVER_END = """    }
    return 0;
}
"""
