"""Few-step students distilled from a many-step teacher (issue 16).

One DDIM or Euler step from pure noise returns the *mean* of the next keyframes, which is no grasp when
the next keyframe is multimodal (which arm moves first, where along the cube the grasp lands):
``docs/results/sampling.md`` measured transfer-cube success fall from 55% at 10 steps to 24% at one.
Knowledge distillation of the sampler (Luhman & Luhman 2021, "Knowledge distillation in iterative
generative models"; the idea behind Consistency Policy's and OneDP's one-step policies) keeps the
modes: a student, initialised from the teacher, learns to map the *same* noise ``z`` in ``S`` steps
(1 or 2) to where the teacher's deterministic ``K``-step sampler (DDIM with eta = 0, or Euler) takes it:

    L_distill = || unrolled_S(student, z, C_student) - clamp(sample_K(teacher, z, C_teacher)) ||^2

Each batch draws fresh noise, so the student sees the teacher's map on every training observation, not a
fixed set of pairs. With the kinematics regularizer on, the loss stays Eq. 9's
``lam * L_distill + (1 - lam) * L_joint`` (the joint targets come from the demos, as in the teacher's
training). The student is an ordinary checkpoint: its config records the teacher and its steps
(``distill_teacher``, ``distill_teacher_steps``) and sets ``denoising_steps = S``; evaluating it needs
no teacher. ``kstar distill`` runs it (the teacher's stores, demos and normalisation statistics).

Measured (``docs/results/sampling.md``): the students fit their teachers on the training states but
keep little of their closed-loop success on the ALOHA tasks (transfer cube 16% at 1 step, 23% at 2,
against the teacher's 55% at 10), so the defaults stay 10 DDIM steps.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

from kstar.exceptions import CheckpointError, KStarError
from kstar.policy.config import PolicyConfig

if TYPE_CHECKING:
    import torch

#: the fine-tuning schedule of a student (the one measured on the two ALOHA tasks, docs/results/sampling.md)
DISTILL_DEFAULTS = {"train_steps": 2000, "lr": 3e-4, "warmup_steps": 100, "checkpoint_every": 500}


def student_config(teacher: str | Path, student_steps: int = 1, teacher_steps: int = 10, **overrides) -> PolicyConfig:
    """The student's config: the teacher's, sampling in ``student_steps`` steps, distilled from ``teacher``."""
    teacher = Path(teacher)
    if not (teacher / "config.json").exists():
        raise CheckpointError(f"{teacher} is not a trained run (no config.json); give a run written by `kstar train`")
    config = PolicyConfig.load(teacher / "config.json")
    if config.action_space != "keyframe_pose":
        raise KStarError(
            f"{teacher} is a {config.policy} run; distillation is for the keyframe policies (KStar, ablations, DP-EE)"
        )
    if not 1 <= student_steps < teacher_steps <= config.train_timesteps:
        raise KStarError(
            f"student steps ({student_steps}) must be at least 1 and fewer than the teacher's ({teacher_steps}), "
            f"which must be at most {config.train_timesteps}"
        )
    changes = DISTILL_DEFAULTS | overrides
    return config.replace(
        denoising_steps=student_steps,
        distill_teacher=str(teacher.resolve()),
        distill_teacher_steps=teacher_steps,
        **changes,
    )


def teacher_data(teacher: str | Path) -> tuple[list[str], list[int] | None]:
    """The stores and demo indices the teacher was trained on (its ``run.json``)."""
    path = Path(teacher) / "run.json"
    if not path.exists():
        raise CheckpointError(f"{teacher} has no run.json; give a run written by `kstar train`")
    info = json.loads(path.read_text())
    return list(info["data"]), info.get("train_episodes")


class Distiller:
    """Per batch: fresh noise and the teacher's clamped ``K``-step sample from it (the student's target)."""

    def __init__(self, config: PolicyConfig):
        from kstar.policy import load_policy  # the package imports this module's siblings first

        self.teacher = load_policy(config.distill_teacher, config.distill_teacher_steps)
        t = self.teacher.config
        if (t.obs_mode, t.robot, t.chunk, t.head) != (config.obs_mode, config.robot, config.chunk, config.head):
            raise KStarError(
                f"the student's config (obs_mode, robot, chunk, head = {config.obs_mode}, {config.robot}, "
                f"{config.chunk}, {config.head}) differs from its teacher's; distil with the teacher's config"
            )

    @property
    def normalizer(self):
        return self.teacher.normalizer

    def weights(self) -> dict:
        """The teacher's weights, the student's starting point."""
        return self.teacher.model.state_dict()

    def __call__(self, batch: dict, text: torch.Tensor) -> dict:
        import torch

        model = self.teacher.model
        noise = torch.randn(len(batch["instruction"]), model.action_dim, device=text.device)
        target, _ = model.sample_action(batch, text, noise=noise)
        return {"distill": (noise, target.clamp(-1, 1))}
