"""Sim-to-sim: an exported policy checked on a second simulator, C MuJoCo, before it goes to a robot.

- :mod:`~asap_robotics.sim2sim.tasks`: each task's observation, reward, reset and command rebuilt by hand
  from ``mujoco.MjData`` (one class per task);
- :mod:`~asap_robotics.sim2sim.deploy`: what they share (joints, action terms, pipelines, sensors);
- :mod:`~asap_robotics.sim2sim.delay`: the action delay line, exact to the simulated time;
- :mod:`~asap_robotics.sim2sim.loop`: the loop (ONNX policy, one world, the task's control rate) and its
  metrics;
- :mod:`~asap_robotics.sim2sim.spec`: ``deploy.json``, the observation and action layout the export writes
  beside ``policy.onnx`` for ``examples/deploy_mujoco.py``.

``python play.py RUN --sim2sim`` runs it; ``benchmarks/sim2sim.py`` compares PPO and ASAP across latencies.
"""

DEFAULT_CUTOFF_HZ = 5.0
"""Where the high-frequency share of action power starts: a tenth of a 50 Hz control rate."""
