"""DAgger-style collection: a policy drives the env while the scripted expert labels every state.

At each env step the expert (envs.expert, run alongside, reading the true state) gives its action
for the state the episode is in; the env executes that label with probability beta and the
policy's action otherwise (Ross et al.'s mixture, drawn per step and episode). What is recorded is
what training reads: the observation before each step, the expert's label as the action, the
simulator state, and done, so envs.dataset.pack_episodes turns it into a shard. The labels are
the expert's corrections from states the policy reaches, where demonstrations only show states
the expert reaches.

The scripted expert is not a state-feedback policy: its phases (approach, descend, close, lift,
...) advance on conditions its own precise motion meets. Where the policy drives most steps it
can grasp and carry the object while the script still waits to descend, and the labels say "open
the gripper, go back above the object" all the way to the bowl (measured: at beta = 0, 33 of 37
of the policy's successes on the placement task; at beta = 0.5, none). So each episode reports
whether the script finished (expert_finished), and experiments.dagger keeps only those; the
"feedback" labeller (LABELLERS) re-reads a grasping script's phase off the state and follows them,
and the "reactive" one (envs/reactive.py) has no phases to lose: its label is a function of the state.

Keys: (reset, expert) = split(episode key) as in envs.expert.rollout, and the policy's key is that
second half too, as sjax.rollout.rollout's. So at beta = 1 an episode is the expert's own
demonstration of that key whatever the policy does, and at beta = 0 it is the policy's own
evaluation episode of that key (both tested); the mixture draws from a fold of the episode key.

Takeover (collect's `takeover`, then `crop`): the policy drives an episode up to a given step and
the expert alone from there, and only the expert's part is kept. Per-step labels along the
policy's path are not chunk targets: a chunked policy executes a window of them open loop, and
where another policy drove they over-correct (BUILD_NOTES: at beta = 0 they trained the staircase
to 0% whoever labelled). The expert's own continuation from the policy's state is a chunk target
at every step: each window of it is what the expert ran, from states the policy reaches.

One compiled program per (env, policy): lax.scan over policy calls (ceil(max_steps / emit)), an
inner lax.scan over the emitted actions; beta and the takeover steps are traced, so every setting
shares it.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sjax import rollout as rollout_lib
from sjax.policy import Policy

MIX_FOLD = 0xB37A  # fold_in tag of an episode key that gives its mixture draws
NEVER = np.iinfo(np.int32).max  # a takeover step no episode reaches: the plain beta-mixture
# the per-step arrays of collect's output (the others are per episode)
STEP_KEYS = ("images", "proprio", "actions", "states", "executed", "label_executed", "done")


def _build(env, policy: Policy, expert):
  calls = math.ceil(env.max_steps / policy.emit)

  def observe(state):
    return state if policy.needs_state else jax.vmap(env.observe)(state)

  def run(params, task_ids, keys, tokens, beta, takeover):
    split = jax.vmap(lambda k: jax.random.split(k, 2))(keys)
    reset_keys, expert_keys = split[:, 0], split[:, 1]
    policy_keys = expert_keys  # as sjax.rollout's: one key per consumer, no draw shared
    mix_keys = jax.vmap(lambda k: jax.random.fold_in(k, MIX_FOLD))(keys)
    state = jax.vmap(env.reset)(reset_keys, task_ids)
    es = jax.vmap(expert.init)(expert_keys, state)
    carry = policy.init(params, observe(state), tokens, policy_keys)

    def env_step(loop, action):
      state, es = loop
      obs = jax.vmap(env.observe)(state)
      new_es, label = jax.vmap(expert.act)(es, state)
      # the script stops with its episode, so expert_finished is where it stood at the end
      es = jax.tree.map(lambda old, new: rollout_lib._select(state.done, old, new), es, new_es)  # pylint: disable=protected-access
      use_label = jax.vmap(lambda k, t, s: jax.random.bernoulli(jax.random.fold_in(k, t), beta) | (t >= s))(
          mix_keys, state.t, takeover) & ~state.done
      executed = jnp.where(use_label[:, None], label, action)
      out = {"images": obs["images"], "proprio": obs["proprio"], "actions": label,
             "states": state.data.qpos, "executed": executed, "label_executed": use_label}
      state = jax.vmap(env.step)(state, executed)  # a no-op once an episode is done
      out["done"] = state.done
      return (state, es), out

    def call(loop, _):
      state, es, carry = loop
      carry, actions, _ = policy.step(params, carry, observe(state))
      (state, es), out = jax.lax.scan(env_step, (state, es), jnp.swapaxes(actions, 0, 1))
      return (state, es, carry), out

    (state, es, _), out = jax.lax.scan(call, (state, es, carry), None, length=calls)
    # (calls, emit, B, ...) -> (B, calls * emit, ...), cut to the env's step limit
    out = jax.tree.map(lambda x: jnp.moveaxis(x.reshape((-1,) + x.shape[2:]), 0, 1)[:, :env.max_steps],
                       out)
    finished = (jnp.ones_like(state.success) if getattr(expert, "finished", None) is None
                else jax.vmap(expert.finished)(es, task_ids))
    out["expert_finished"] = finished
    out["unstable"] = state.unstable
    return state.success & ~state.unstable, out

  return jax.jit(run)


_CACHE: dict[tuple, Any] = {}  # (id(env), id(policy), id(expert)) -> (env, policy, expert, jitted)
_EXPERTS: dict[tuple, Any] = {}  # (id(env), labeller) -> (env, its expert)
# "script": envs.expert's state machine as it makes demonstrations; "feedback": the same with its
# place / lift phase re-read off the state (envs.expert.make(feedback=True)), for low beta;
# "reactive": envs.reactive's state-feedback controller (no phases: its label is a function of the
# state), for data it made itself (gen_data --expert=reactive).
LABELLERS = ("script", "feedback", "reactive")


def labeller(env, name: str = "script"):
  """The labelling expert `name` (LABELLERS) of env, made once per env so that every collect call
  with it reuses one compiled program."""
  if name not in LABELLERS:
    raise ValueError(f"labeller {name!r} is not one of {LABELLERS}")
  if (id(env), name) not in _EXPERTS:
    import envs.expert  # pylint: disable=g-import-not-at-top
    import envs.reactive  # pylint: disable=g-import-not-at-top
    ex = envs.reactive.make(env) if name == "reactive" else envs.expert.make(env, feedback=name == "feedback")
    _EXPERTS[(id(env), name)] = (env, ex)
  return _EXPERTS[(id(env), name)][1]


def collect(env, policy: Policy, params, task_ids, keys, *, tokens=None, beta: float,
            expert=None, takeover=None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
  """Runs N episodes under the beta-mixture of the expert's labels and the policy's actions.

  Args:
    env: an envs Env.
    policy, params: a batched sjax.policy.Policy and its params (as sjax.rollout.rollout).
    task_ids: int (N,); keys: (N,) typed or uint32 (N, 2), one per episode; tokens: int32 (N, L).
    beta: probability in [0, 1] that a step executes the expert's label instead of the policy's action.
    expert: the labelling expert (unbatched init / act); None: labeller(env), the script.
    takeover: int (N,) or None: from its step takeover[i] on, episode i executes the expert's labels
      whatever beta draws (0: the expert's own episode; None: never); `crop` keeps that part.
  Returns:
    (success bool (N,) of the mixture's episodes, numpy per-step dict over T = env.max_steps:
    images uint8 (N, T, C, R, R, 3), proprio (N, T, P), actions (N, T, A) the expert's labels,
    states (N, T, nq), executed (N, T, A) the actions the env ran, label_executed bool (N, T)
    whether the label ran (False after the episode ended), done bool (N, T) after each step,
    expert_finished bool (N,) whether the expert's script went through every stage of the task
    (Expert.finished; True where the expert does not say): a success it did not follow was
    labelled by a script that had lost track of the state), unstable bool (N,) the physics diverged).
  """
  if not 0.0 <= beta <= 1.0:
    raise ValueError(f"beta must be in [0, 1], got {beta}")
  expert = labeller(env) if expert is None else expert
  task_ids, keys, tokens, _, n, _ = rollout_lib.prepare_episodes(
      "dagger.collect", env, task_ids, keys, tokens, None)
  takeover = np.full((n,), NEVER, np.int64) if takeover is None else np.asarray(takeover)
  if takeover.shape != (n,) or not np.issubdtype(takeover.dtype, np.integer) or (takeover < 0).any():
    raise ValueError(f"dagger.collect: takeover must be non-negative ints of shape ({n},) (one step "
                     f"per episode), got {takeover.dtype} {takeover.shape}")
  takeover = np.minimum(takeover, NEVER).astype(np.int32)
  takeover = np.concatenate([takeover, np.repeat(takeover[:1], task_ids.shape[0] - n)])  # as prepare pads
  key = (id(env), id(policy), id(expert))
  if key not in _CACHE:
    _CACHE[key] = (env, policy, expert, _build(env, policy, expert))  # holding them keeps the ids valid
  fn = _CACHE[key][3]
  success, out = jax.block_until_ready(fn(params, task_ids, keys, tokens, jnp.float32(beta),
                                          jnp.asarray(takeover)))
  return np.asarray(success)[:n], {k: np.asarray(v)[:n] for k, v in out.items()}


def executed_fraction(label_executed, length, reached) -> float:
  """The fraction of the reached episodes' steps that executed the label: label_executed bool (N, T)
  (False past each episode's end), length int (N,) of the packed episodes, reached bool (N,) (crop's;
  an unreached episode keeps one unused step that must not count)."""
  reached = np.asarray(reached, bool)
  return float(np.asarray(label_executed)[reached].sum() / max(int(np.asarray(length)[reached].sum()), 1))


def crop(traj: dict[str, np.ndarray], start) -> tuple[dict[str, np.ndarray], np.ndarray]:
  """The episodes of collect's output from their step start[i] on (where the expert took over).

  Per-step arrays (STEP_KEYS) are shifted left by start, the last step repeated past the end, and
  done marks the new last step, so envs.dataset.pack_episodes gives each episode length L - start
  (L its collected length). Returns (traj, reached bool (N,)): whether the episode was still running
  at start (one that had ended keeps a single step and must not be used).
  """
  start = np.asarray(start, np.int64)
  done = np.asarray(traj["done"])
  n, t = done.shape
  if start.shape != (n,) or (start < 0).any():
    raise ValueError(f"crop: start must be non-negative ints of shape ({n},), got {start.shape}")
  length = np.where(done.any(1), done.argmax(1) + 1, t)
  reached = start < length
  new_length = np.where(reached, length - start, 1)
  steps = np.minimum(start[:, None] + np.arange(t)[None], t - 1)
  out = dict(traj)
  for k in STEP_KEYS:
    v = np.asarray(traj[k])
    out[k] = np.take_along_axis(v, steps.reshape(steps.shape + (1,) * (v.ndim - 2)), 1)
  within = np.arange(t)[None] < new_length[:, None]
  out["done"] = np.arange(t)[None] >= new_length[:, None] - 1
  out["label_executed"] = out["label_executed"] & within
  return out, reached
