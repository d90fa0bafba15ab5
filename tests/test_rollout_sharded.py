"""Sharding: over 2 forced host devices, with padding, episodes give the same results as on 1."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np

SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    sys.path.insert(0, sys.argv[1])
    from test_rollout import _fake_env, _expert_init, _expert_act
    from sjax import policy as policy_lib, rollout as rollout_lib
    assert jax.device_count() == 2, jax.devices()
    env = _fake_env()
    pol = policy_lib.scripted_policy(_expert_init, _expert_act)
    keys = jax.random.split(jax.random.key(7), 5)  # 5 episodes: padded to 6 over 2 devices
    out = rollout_lib.rollout(env, pol, {}, np.arange(5) % 2, keys)
    print(json.dumps({"success": out["success"].tolist(), "steps": out["steps"].tolist()}))
""")


def test_sharded_rollout_over_two_devices_with_padding_matches_one_device():
  from test_rollout import _fake_env, _expert_init, _expert_act  # pylint: disable=g-import-not-at-top
  from sjax import policy as policy_lib, rollout as rollout_lib  # pylint: disable=g-import-not-at-top
  env = {k: v for k, v in os.environ.items()}
  env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
  here = os.path.dirname(os.path.abspath(__file__))
  proc = subprocess.run([sys.executable, "-c", SCRIPT, here], env=env, capture_output=True, text=True,
                        timeout=600, cwd=os.path.dirname(here))
  assert proc.returncode == 0, proc.stderr[-2000:]
  two = json.loads(proc.stdout.strip().splitlines()[-1])
  one = rollout_lib.rollout(_fake_env(), policy_lib.scripted_policy(_expert_init, _expert_act), {},
                            np.arange(5) % 2, jax.random.split(jax.random.key(7), 5))
  assert two["success"] == one["success"].tolist() and two["steps"] == one["steps"].tolist()
