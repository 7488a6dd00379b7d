"""The physics shortcut of :class:`craneassist.sim.config.ShortcutConfig`, applied by the World.

Off by default; with it on the simulated world differs slightly from the reference physics
(see the config's docstring).
"""

from __future__ import annotations

from collections.abc import Sequence

from craneassist.errors import InvalidInput
from craneassist.sim.config import ShortcutConfig


class Shortcuts:
    """Keeps a spawned pile asleep while the grapple is away.

    Args:
        p: the ``pybullet`` module; client: the world's client id.
        cfg: which shortcuts are on.
    """

    def __init__(self, p, client: int, cfg: ShortcutConfig):
        if not cfg.freeze_clearance >= 0:
            raise InvalidInput(f"freeze_clearance must be >= 0 [m], got {cfg.freeze_clearance!r}")
        self._p, self._c, self.cfg = p, client, cfg
        #: the logs kept asleep now (empty once woken)
        self.frozen: tuple[int, ...] = ()

    def reset(self, log_ids: Sequence[int]) -> None:
        """After a reset: put the spawned pile's logs to sleep."""
        p = self._p
        self.frozen = tuple(log_ids) if self.cfg.freeze_logs else ()
        flags = p.ACTIVATION_STATE_ENABLE_SLEEPING | p.ACTIVATION_STATE_SLEEP
        for b in self.frozen:
            p.changeDynamics(b, -1, activationState=flags, physicsClientId=self._c)

    def unfreeze(self) -> None:
        """Wake the frozen logs for the rest of the episode."""
        p = self._p
        flags = p.ACTIVATION_STATE_WAKE_UP | p.ACTIVATION_STATE_DISABLE_SLEEPING
        for b in self.frozen:
            p.changeDynamics(b, -1, activationState=flags, physicsClientId=self._c)
        self.frozen = ()

    def before_step(self, crane_id: int, grapple_links: Sequence[int]) -> None:
        """Before a control step's physics: wake the pile if a grapple link (head, jaws of
        ``crane_id``) is within ``freeze_clearance`` of a log, else keep it asleep."""
        if not self.frozen:
            return
        p, c, d = self._p, self._c, self.cfg.freeze_clearance
        near = any(
            p.getClosestPoints(crane_id, b, d, linkIndexA=link, physicsClientId=c)
            for b in self.frozen
            for link in grapple_links
        )
        if near:
            self.unfreeze()
            return
        for b in self.frozen:  # PyBullet may wake an island on its own
            p.changeDynamics(b, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=c)
