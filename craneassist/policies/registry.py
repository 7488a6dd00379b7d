"""Policy registry: built-ins registered explicitly, third-party plugins by entry point.

Another package adds a policy with an entry point in the ``craneassist.policies`` group
(``name = "package.module:factory"``); it is read lazily, only when a name is not found.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

from craneassist.errors import InvalidInput, UnknownName
from craneassist.policies.base import Policy

Factory = Callable[..., Policy] | str  # a callable, or "module:attr" imported on use

_REGISTRY: dict[str, Factory] = {}
ENTRY_POINT_GROUP = "craneassist.policies"
#: file suffixes that ``load`` treats as a checkpoint path
CHECKPOINT_SUFFIXES = (".zip", ".pt", ".pth")


def register(name: str, factory: Factory, *, overwrite: bool = False) -> None:
    """Make ``load(name)`` call ``factory(**kwargs)``."""
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise InvalidInput(f"policy name must be a non-empty word, got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise InvalidInput(f"policy {name!r} is already registered (pass overwrite=True)")
    _REGISTRY[name] = factory


def available() -> list[str]:
    """Names ``load`` knows now (built-ins and registered plugins; entry points once read)."""
    return sorted(_REGISTRY)


def _resolve(factory: Factory) -> Callable[..., Policy]:
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        return getattr(importlib.import_module(module), attr)
    return factory


def _read_entry_points() -> None:
    from importlib.metadata import entry_points

    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name not in _REGISTRY:
            _REGISTRY[ep.name] = ep.value


def load(name_or_path: str | Path, **kwargs) -> Policy:
    """A policy by registry name (``"zero"``, ``"scripted"``, ``"servo"``, ``"ppo"``,
    ``"ppo-clone"``, a plugin's name) or by checkpoint path (``*.zip``); ``"a.zip+b.zip+..."``
    drives learned policies as one
    (:class:`~craneassist.policies.ensemble.EnsemblePolicy`).

    Raises:
        UnknownName: no such policy; the message lists the known ones and the nearest.
        InvalidInput: a checkpoint path that does not exist or cannot be read.
    """
    key = str(name_or_path)
    path = Path(key)
    if key not in _REGISTRY and "+" in key and not path.exists():
        # "a.zip+b.zip+...": the members driven as one (craneassist.policies.ensemble)
        from craneassist.policies.ensemble import EnsemblePolicy

        policy = EnsemblePolicy([load(part, **kwargs) for part in key.split("+")])
        policy.name = key
        return policy
    if key not in _REGISTRY and (path.suffix in CHECKPOINT_SUFFIXES or path.exists()):
        if not path.is_file():
            raise InvalidInput(f"checkpoint not found: {path}")
        from craneassist.policies.ppo import PPOPolicy

        policy = PPOPolicy.from_checkpoint(path, **kwargs)
        policy.name = policy.name or path.stem
        return policy
    if key not in _REGISTRY:
        _read_entry_points()
    if key not in _REGISTRY:
        raise UnknownName("policy", key, available(), hint="Or pass a checkpoint path (*.zip).")
    policy = _resolve(_REGISTRY[key])(**kwargs)
    if not isinstance(policy, Policy):
        raise InvalidInput(
            f"policy factory for {key!r} returned {type(policy).__name__}, not a Policy"
        )
    policy.name = key
    return policy


register("zero", "craneassist.policies.base:ZeroPolicy")
register("scripted", "craneassist.policies.scripted:ScriptedExpert")
register("servo", "craneassist.policies.servo:teacher")
register("ppo", "craneassist.policies.ppo:load_shipped")
register("ppo-clone", "craneassist.policies.ppo:load_clone")
