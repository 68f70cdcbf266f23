"""Actor models: rsl-rl's MLP actor plus the prediction head that ASAP trains.

ASAP's predictor π_P is one linear layer on the actor's last hidden layer, with the action dimension as
its output. It is only a loss target: it never chooses actions, so :class:`PredictorMLPModel` keeps
``forward()`` (and thus sampling, log-probabilities, entropy and KL in rsl-rl's PPO) exactly as
:class:`rsl_rl.models.MLPModel` has it, and the inherited ``as_jit()`` / ``as_onnx()`` copy only the
normalizer, the MLP and the deterministic output: an exported policy carries no predictor weights.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from rsl_rl.models import MLPModel
from tensordict import TensorDict
from torch import nn
from torch.nn import functional as F


class PredictorMLPModel(MLPModel):
    """:class:`rsl_rl.models.MLPModel` with a linear predictor head on its last hidden layer.

    Takes the same constructor arguments as ``MLPModel``; name it as the actor's ``class_name`` in the
    runner config (``asap_robotics.rl.models:PredictorMLPModel``). Its ``state_dict`` is ``MLPModel``'s plus
    ``predictor.weight`` and ``predictor.bias``.

    The head needs the action mean to be the output of the MLP's last ``nn.Linear`` (rsl-rl's
    ``GaussianDistribution``); distributions that reshape the output (Beta, heteroscedastic Gaussian) are
    refused.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (256, 256, 256),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
    ) -> None:
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        output_layer = self.mlp[-1]
        if not isinstance(output_layer, nn.Linear) or output_layer.out_features != output_dim:
            raise ValueError(
                "PredictorMLPModel needs an MLP whose last layer is the Linear producing the action mean "
                f"(e.g. rsl_rl.modules:GaussianDistribution); got {output_layer} for output_dim={output_dim}"
            )
        self.predictor = nn.Linear(output_layer.in_features, output_dim)

    def last_hidden(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Activation of the last hidden layer for the (normalized) actor observations in ``obs``."""
        hidden = self.get_latent(obs)
        # Every layer but the output Linear; slicing rsl-rl's MLP (a Sequential subclass) would rebuild it.
        for layer in list(self.mlp)[:-1]:
            hidden = layer(hidden)
        return hidden

    def mlp_output_and_prediction(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw MLP output (what ``forward()`` feeds the distribution) and the prediction, in one pass.

        The output layer and the head read the same hidden layer, so they run as one matmul with their
        weights stacked: on a GPU a small-batch matmul costs its launch more than its rows, and the update
        saves the head's own forward matmul and two backward ones (and the gradient add where the two
        branches meet).
        """
        hidden = self.last_hidden(obs)
        output_layer = self.mlp[-1]
        weight = torch.cat((output_layer.weight, self.predictor.weight))
        bias = torch.cat((output_layer.bias, self.predictor.bias))
        mlp_output, prediction = F.linear(hidden, weight, bias).split(output_layer.out_features, dim=-1)
        return mlp_output, prediction

    def mean_and_prediction(self, obs: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Action mean μ(s) (pre-clip, what ``forward()`` returns deterministically) and prediction π_P(s)."""
        mlp_output, prediction = self.mlp_output_and_prediction(obs)
        mean = (
            self.distribution.deterministic_output(mlp_output)
            if self.distribution is not None
            else mlp_output
        )
        return mean, prediction
