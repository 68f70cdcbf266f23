"""A trained actor as deployable files: ONNX (``policy.onnx``) and TorchScript (``policy.pt``).

Both are rsl-rl's export copies of the actor (``as_onnx()`` / ``as_jit()``): its observation normalizer,
its MLP and the distribution's deterministic output (the Gaussian's mean), never ASAP's predictor head,
which does not act. They take one tensor, ``obs`` (batch, obs_dim): the actor's observation groups
concatenated in the actor's order (reach: the ``policy`` group), and return ``actions`` (batch,
num_actions), before the env's action scaling. The batch size is free.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import warnings
from collections.abc import Iterator

import torch
from rsl_rl.models import MLPModel

from asap_robotics.files import atomic_output

ONNX_NAME = "policy.onnx"
TORCHSCRIPT_NAME = "policy.pt"
ONNX_OPSET = 18
"""rsl-rl's own export opset."""


@contextlib.contextmanager
def quiet_onnx_exporter() -> Iterator[None]:
    """The exporter's reports of its passes (stdout), its warnings about torch.export internals and its
    log lines about optional packages are not for the user of play.py: hold them back."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def export_onnx(actor: MLPModel, path: str) -> None:
    """Write ``actor`` as an ONNX graph to ``path``, atomically, with a free batch dimension."""
    model = actor.as_onnx(verbose=False).to("cpu").eval()
    (obs,) = model.get_dummy_inputs()
    # Two rows, so that the traced graph cannot specialize the batch dimension to 1.
    obs = obs.expand(2, -1).contiguous()
    # The exporter picks its writer from the suffix.
    with atomic_output(path, suffix=".onnx") as tmp, quiet_onnx_exporter():
        torch.onnx.export(
            model,
            (obs,),
            tmp,
            input_names=model.input_names,
            output_names=model.output_names,
            opset_version=ONNX_OPSET,
            dynamic_shapes=({0: torch.export.Dim("batch")},),
            external_data=False,
        )


def export_torchscript(actor: MLPModel, path: str) -> None:
    """Write ``actor`` as a TorchScript module to ``path``, atomically."""
    # torch deprecates TorchScript, but it is what deployment code loads (libtorch, Isaac Lab's policies).
    with warnings.catch_warnings():
        warnings.filterwarnings(
            "ignore", message=".*torch.jit.script.* is deprecated", category=DeprecationWarning
        )
        scripted = torch.jit.script(actor.as_jit().to("cpu").eval())
    with atomic_output(path) as tmp:
        scripted.save(tmp)


def export_policy(actor: MLPModel, folder: str) -> tuple[str, str]:
    """Write ``policy.onnx`` and ``policy.pt`` of ``actor`` into ``folder``; returns their paths."""
    os.makedirs(folder, exist_ok=True)
    onnx_path = os.path.join(folder, ONNX_NAME)
    torchscript_path = os.path.join(folder, TORCHSCRIPT_NAME)
    export_onnx(actor, onnx_path)
    export_torchscript(actor, torchscript_path)
    return onnx_path, torchscript_path
