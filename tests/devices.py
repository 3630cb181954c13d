"""Run a test body in a fresh interpreter with n XLA CPU devices (the device count is
fixed when JAX starts, so a sharded run needs its own process). The paper's Case 2 design
comes from this process (designs.py: one per test process), pickled: the subprocess then
pays for JAX and its runs, not again for the design."""

import json
import os
import subprocess
import sys
import textwrap
from importlib import resources

import jaxsync

from designs import shared_design_file

PREAMBLE = """
import json
import numpy as np, jax
import pickle
import sys
import jaxsync
from importlib import resources
from jaxsync.sim.network import assemble, pack
from jaxsync.sim.batch import run_batch
assert len(jax.devices()) == {n}, jax.devices()
with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
    s = jaxsync.load_scenario(f)
with open(sys.argv[1], "rb") as fh:
    d = pickle.load(fh)
assert isinstance(d, jaxsync.Design)
"""


def run_on_cpu_devices(n: int, body: str, tmp_path, timeout: float = 300) -> dict:
    """Run ``body`` (with ``s``, ``d`` = paper Case 2 and its design, ``np``, ``json``,
    ``assemble``, ``pack``, ``run_batch`` defined) on ``n`` CPU devices; it prints one
    JSON object last, which is returned."""
    script = tmp_path / f"on_{n}_devices.py"
    script.write_text(PREAMBLE.format(n=n) + textwrap.dedent(body))
    with resources.as_file(resources.files("jaxsync") / "scenarios" / "paper_case2.toml") as f:
        design_file = shared_design_file(jaxsync.load_scenario(f), tmp_path)
    # the session's XLA_FLAGS (tests/conftest.py) and the device count
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={n}"
    env = dict(os.environ, XLA_FLAGS=flags.strip())
    out = subprocess.run([sys.executable, str(script), str(design_file)], capture_output=True,
                         text=True, env=env, timeout=timeout)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])
