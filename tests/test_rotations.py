"""The torch quaternion helpers against MuJoCo's own quaternion functions."""

from __future__ import annotations

import mujoco
import numpy as np
import torch

from asap_robotics import rotations as rot


def random_quats(n: int, generator: torch.Generator) -> torch.Tensor:
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
    return q / q.norm(dim=-1, keepdim=True)


def test_quat_mul_matches_mujoco() -> None:
    generator = torch.Generator().manual_seed(0)
    q1, q2 = random_quats(50, generator), random_quats(50, generator)
    ours = rot.quat_mul(q1, q2)
    for a, b, got in zip(q1.numpy(), q2.numpy(), ours.numpy(), strict=True):
        expected = np.zeros(4)
        mujoco.mju_mulQuat(expected, a, b)
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_quat_from_euler_xyz_is_extrinsic_xyz_as_mujoco() -> None:
    generator = torch.Generator().manual_seed(1)
    angles = (torch.rand(50, 3, generator=generator, dtype=torch.float64) - 0.5) * 2 * torch.pi
    ours = rot.quat_from_euler_xyz(*angles.unbind(-1))
    for euler, got in zip(angles.numpy(), ours.numpy(), strict=True):
        expected = np.zeros(4)
        mujoco.mju_euler2Quat(expected, euler, "XYZ")  # upper case: axes fixed in the world
        np.testing.assert_allclose(got, expected, atol=1e-12)


def test_quat_apply_and_frames_match_mujoco() -> None:
    generator = torch.Generator().manual_seed(2)
    q = random_quats(20, generator)
    v = torch.randn(20, 3, generator=generator, dtype=torch.float64)
    rotated = rot.quat_apply(q, v)
    for qi, vi, got in zip(q.numpy(), v.numpy(), rotated.numpy(), strict=True):
        expected = np.zeros(3)
        mujoco.mju_rotVecQuat(expected, vi, qi)
        np.testing.assert_allclose(got, expected, atol=1e-12)
    back, _ = rot.subtract_frame_transforms(torch.zeros_like(v), q, rotated)
    torch.testing.assert_close(back, v)
    assert torch.allclose(
        rot.quat_error_magnitude(
            q,
            rot.quat_mul(
                q,
                rot.quat_from_euler_xyz(
                    torch.full((20,), 0.3, dtype=torch.float64),
                    torch.zeros(20, dtype=torch.float64),
                    torch.zeros(20, dtype=torch.float64),
                ),
            ),
        ),
        torch.full((20,), 0.3, dtype=torch.float64),
    )
