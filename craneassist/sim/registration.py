"""The gymnasium registration of ``craneassist/MultiLogGrasp-v0``.

``import craneassist`` calls :func:`register_with_gymnasium`: if gymnasium is already imported
the env is registered at once; if it is installed but not yet imported, the registration runs
right after gymnasium's own import (gymnasium costs ~0.1-0.3 s to import, which
``import craneassist`` does not pay); without gymnasium nothing happens. Either way
``gym.make("craneassist/MultiLogGrasp-v0")`` works once both are imported.
"""

from __future__ import annotations

import importlib.util
import sys

#: The env's gymnasium id.
ENV_ID = "craneassist/MultiLogGrasp-v0"
#: The env class, as gymnasium imports it on ``make``.
ENTRY_POINT = "craneassist.sim.env:MultiLogGraspEnv"
#: The TimeLimit of ``gym.make``: the paper's 200 actions (10 s at 20 Hz), ``EpisodeConfig.steps``.
MAX_EPISODE_STEPS = 200


def register() -> None:
    """Register :data:`ENV_ID` with gymnasium (idempotent; imports gymnasium)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=ENTRY_POINT, max_episode_steps=MAX_EPISODE_STEPS)


class _AfterGymnasiumImport:
    """A ``sys.meta_path`` finder: finds gymnasium as the other finders do, and registers the
    env once gymnasium has loaded (duck-typed: ``importlib.abc`` costs ~7 ms to import)."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)  # one shot; the lookup below must not find us again
        spec = importlib.util.find_spec(name)
        loader = getattr(spec, "loader", None)
        if loader is None or not hasattr(loader, "exec_module"):
            return spec
        exec_module = loader.exec_module

        def exec_then_register(module) -> None:
            exec_module(module)
            try:
                register()
            except Exception:  # a failed registration must not fail gymnasium's import
                import logging

                logging.getLogger(__name__).exception("could not register %s", ENV_ID)

        loader.exec_module = exec_then_register
        return spec


def register_with_gymnasium() -> None:
    """Register now if gymnasium is imported, right after its import if it is installed."""
    if "gymnasium" in sys.modules:
        register()
    elif importlib.util.find_spec("gymnasium") is not None:
        if not any(isinstance(f, _AfterGymnasiumImport) for f in sys.meta_path):
            sys.meta_path.insert(0, _AfterGymnasiumImport())
