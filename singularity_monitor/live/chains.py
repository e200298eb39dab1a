"""Several chains in one monitor (issue 20 §2): the ``chains`` parameter and its nested
per-chain parameters, without ROS.

``chains: [left, right]`` names the chains; ``<chain>.base_link`` and ``<chain>.tip_link``
set each one, and any parameter of :data:`CHAIN_PARAMETERS` may be given per chain as
``<chain>.<name>`` (unset: the node's top-level value, which is the one-chain form's
parameter). :func:`chain_config` turns the top-level configuration and one chain's values into
that chain's :class:`~singularity_monitor.live.monitor_config.MonitorConfig`, so every chain's
model, window and statuses are those of a one-chain monitor: one implementation of each rule.
The offline commands read the same entries from a monitor params file
(:func:`chain_configs_from_params`).
"""
from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from typing import Any

from singularity_monitor.errors import ConfigError
from singularity_monitor.live.monitor_config import MonitorConfig

__all__ = ["CHAIN_PARAMETERS", "chain_config", "chain_configs_from_params", "check_chain_names",
           "parameter_name", "status_task"]

#: the parameters a chain may set for itself (every one that defines its margins model)
CHAIN_PARAMETERS = ("base_link", "tip_link", "lambda_0", "reference", "rows", "length_scale",
                    "locations", "joint_uncertainty", "joint_uncertainties",
                    "translation_uncertainty", "rotation_uncertainty", "translation_range")
#: a chain name is one ROS name token: it is a parameter prefix and a topic namespace
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")


def parameter_name(chain: str, name: str) -> str:
    """The nested parameter ``<chain>.<name>``."""
    return f"{chain}.{name}"


def status_task(chain: str, task: str) -> str:
    """A chain's diagnostic task: ``<chain> <task>`` (status ``<node>: <chain> <task>``)."""
    return f"{chain} {task}" if chain else task


def check_chain_names(names: Sequence[str]) -> tuple[str, ...]:
    """The chain names, checked: ROS name tokens, distinct, not a parameter's name;
    ConfigError naming the bad one."""
    top = {s.name for s in MonitorConfig.specs()}
    seen: set[str] = set()
    for name in names:
        if not isinstance(name, str) or not _NAME.match(name):
            raise ConfigError(f"chains: {name!r} is not a chain name (a letter, then letters, "
                              "digits or '_': it names parameters and topics)")
        if name in seen:
            raise ConfigError(f"chains: {name!r} is given twice")
        if name in top:
            raise ConfigError(f"chains: {name!r} is a parameter's name")
        seen.add(name)
    return tuple(names)


def chain_config(top: MonitorConfig, chain: str, values: Mapping[str, Any]) -> MonitorConfig:
    """Chain ``chain``'s configuration: ``top`` with the chain's own ``values`` (by
    parameter name; None or missing: the top-level value). ConfigError naming the chain."""
    unknown = sorted(set(values) - set(CHAIN_PARAMETERS))
    if unknown:
        raise ConfigError(f"chain {chain!r}: {', '.join(unknown)} cannot be set per chain "
                          f"(per chain: {', '.join(CHAIN_PARAMETERS)})")
    own = {k: v for k, v in values.items() if v is not None}
    try:
        config = MonitorConfig.from_values(dict(top.values(), chains=(), **own))
    except ConfigError as exc:
        raise ConfigError(f"chain {chain!r}: {exc}") from None
    if not config.base_link or not config.tip_link:
        raise ConfigError(f"chain {chain!r}: set {parameter_name(chain, 'base_link')} and "
                          f"{parameter_name(chain, 'tip_link')}")
    return config


def chain_configs_from_params(params: Mapping[str, Any]) -> dict[str, MonitorConfig]:
    """Every chain's configuration from a monitor params file's ``ros__parameters`` (nested
    ``<chain>: {base_link: ...}`` as YAML writes it, or flat ``<chain>.base_link`` keys);
    ``{"": config}`` for a file without ``chains``. ConfigError with a reason."""
    chains = check_chain_names(list(params.get("chains") or ()))
    nested: dict[str, dict[str, Any]] = {c: {} for c in chains}
    top: dict[str, Any] = {}
    names = {s.name for s in MonitorConfig.specs()}
    for key, value in params.items():
        head, dot, tail = str(key).partition(".")
        if head in nested and dot:
            nested[head][tail] = value
        elif key in nested:
            if not isinstance(value, Mapping):
                raise ConfigError(f"chain {key!r}: expected its parameters (base_link: ...)")
            nested[str(key)].update(value)
        elif key in names:
            top[str(key)] = [] if value is None and MonitorConfig.spec(key).is_array else value
        else:
            raise ConfigError(f"unknown parameter {key!r} (not a chain of chains: "
                              f"[{', '.join(chains)}])")
    config = MonitorConfig.from_values(top)
    if not chains:
        return {"": config}
    return {c: chain_config(config, c, nested[c]) for c in chains}
