"""
Composable cost layers (modelled on nav2_costmap_2d's layered costmap): base, registry, combine.

A layer owns one float64 array on the grid (and optionally a mask of the voxels it knows). It

- **updates** from its inputs (:meth:`Layer.update`: the occupancy counts H, the scene's
  obstacles or keep-out boxes, ... as given by a context object, see
  :class:`hacoll_ros.core.maps.cost_layers.LayerContext`);
- **says whether it is current** (:meth:`Layer.is_current`: it has seen the version of every
  input it declares in ``inputs``); a layer that is current is not recomputed;
- **contributes** to the combined map by its ``rule`` (``add``, ``max`` or ``overwrite``)
  with its ``weight``.

The combined cost is built in exactly one place, :func:`combine`: starting from zeros, in list
order, ``add``: ``master += weight * values``; ``max``: ``master = max(master, weight *
values)``; ``overwrite``: ``master = weight * values`` where the layer knows the voxel (its
mask; everywhere without one).

Registry: a layer class registers itself by name with :func:`register`. The module
``hacoll_ros/core/maps/layers/<name>.py`` is imported on the first look-up of ``<name>``, so adding
a layer is one module here plus one entry in a ``layers`` list. A layer in another package gets
``module: package.module`` in its (YAML) entry; that module is imported before the look-up.
``docs/cost_layers.md`` walks through the shipped example, ``keepout``.

Layer list entries (:func:`parse_layers`): a string ``name`` or ``name:rule`` or
``name:rule:weight`` (the ROS parameter form), or a mapping ``{name, rule, weight, module,
...layer options}`` (YAML). The paper's two cost modes are the presets :data:`PRESETS`:
``occ`` (eq. 6) = ``occupancy + obstacles`` and ``occ_sdf`` (eq. 7) = ``penetration +
obstacles``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import importlib
import math
import pkgutil
from typing import Any, ClassVar, Iterable, Mapping, Sequence

import numpy as np

from hacoll_ros.core.errors import ConfigError

#: Combination rules of :func:`combine`.
RULES = ('add', 'max', 'overwrite')

#: The paper's cost modes as layer lists: eq. (6) and eq. (7).
PRESETS: Mapping[str, tuple[str, ...]] = {
    'occ': ('occupancy', 'obstacles'),
    'occ_sdf': ('penetration', 'obstacles'),
}

_REGISTRY: dict[str, type] = {}


def register(cls: type) -> type:
    """Class decorator: register a :class:`Layer` subclass under its ``name``."""
    name = getattr(cls, 'name', '')
    if not isinstance(name, str) or not name.isidentifier():
        raise ConfigError(f'layer class {cls.__name__} needs a name that is an identifier, '
                          f'got {name!r}')
    if getattr(cls, 'default_rule', None) not in RULES:
        raise ConfigError(f'layer {name}: default_rule must be one of {RULES}')
    other = _REGISTRY.get(name)
    if other is not None and other is not cls \
            and (other.__module__, other.__qualname__) != (cls.__module__, cls.__qualname__):
        raise ConfigError(f'layer name {name!r} is already registered by {other.__module__}')
    _REGISTRY[name] = cls
    return cls


def available_layers() -> tuple[str, ...]:
    """Names of the layers registered or shipped in this package (``layers/<name>.py``)."""
    names = set(_REGISTRY)
    names.update(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith('_'))
    return tuple(sorted(names))


def layer_class(name: str, module: str | None = None) -> type:
    """
    Return the registered class of layer ``name``.

    Imports ``module`` (when given) or ``hacoll_ros.core.maps.layers.<name>`` on first use.

    Raises
    ------
    ConfigError
        No such layer (the message lists the available ones).

    """
    if name not in _REGISTRY:
        target = module or (f'{__name__}.{name}' if name.isidentifier() else None)
        if target is not None:
            try:
                importlib.import_module(target)
            except ModuleNotFoundError as exc:
                if module is not None or exc.name != target:
                    raise ConfigError(f'layer {name!r}: cannot import {target}: {exc}') \
                        from None
    if name not in _REGISTRY:
        raise ConfigError(f'unknown cost layer {name!r}; available: '
                          f'{", ".join(available_layers())}')
    return _REGISTRY[name]


@dataclass(frozen=True)
class LayerSpec:
    """
    One entry of a ``layers`` list.

    Parameters
    ----------
    name
        Registered layer name.
    rule
        ``add`` | ``max`` | ``overwrite``; ``None`` = the layer's ``default_rule``.
    weight
        Factor of the layer's values in :func:`combine` (finite).
    options
        Layer-specific options (checked by the layer class).
    module
        Module to import before looking the name up (a layer outside this package).

    """

    name: str
    rule: str | None = None
    weight: float = 1.0
    options: Mapping[str, Any] = field(default_factory=dict)
    module: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ConfigError(f'layer name must be an identifier, got {self.name!r}')
        if self.rule is not None and self.rule not in RULES:
            raise ConfigError(f'layer {self.name}: rule must be one of {RULES}, got '
                              f'{self.rule!r}')
        try:
            w = float(self.weight)
        except (TypeError, ValueError):
            w = math.nan
        if isinstance(self.weight, bool) or not math.isfinite(w):
            raise ConfigError(f'layer {self.name}: weight must be a finite number, got '
                              f'{self.weight!r}')
        object.__setattr__(self, 'weight', w)
        object.__setattr__(self, 'options', dict(self.options))

    def label(self) -> str:
        """Return the string form ``name[:rule[:weight]]`` (options not included)."""
        if self.rule is None and self.weight == 1.0:
            return self.name
        rule = self.rule or layer_class(self.name, self.module).default_rule
        return f'{self.name}:{rule}' + ('' if self.weight == 1.0 else f':{self.weight:g}')


def _parse_one(entry: Any, index: int) -> LayerSpec:
    if isinstance(entry, LayerSpec):
        return entry
    if isinstance(entry, str):
        parts = [p.strip() for p in entry.strip().split(':')]
        if not parts[0] or len(parts) > 3:
            raise ConfigError(f'layers[{index}]: expected name[:rule[:weight]], got {entry!r}')
        weight: Any = 1.0
        if len(parts) == 3:
            try:
                weight = float(parts[2])
            except ValueError:
                raise ConfigError(f'layers[{index}]: weight {parts[2]!r} is not a number') \
                    from None
        return LayerSpec(parts[0], parts[1] if len(parts) > 1 and parts[1] else None, weight)
    if isinstance(entry, Mapping):
        cfg = dict(entry)
        if 'name' not in cfg:
            raise ConfigError(f'layers[{index}]: a mapping entry needs name, got {entry!r}')
        name = cfg.pop('name')
        rule = cfg.pop('rule', None)
        weight = cfg.pop('weight', 1.0)
        module = cfg.pop('module', None)
        return LayerSpec(name, rule, weight, cfg, module)
    raise ConfigError(f'layers[{index}]: expected a string or a mapping, got {entry!r}')


def parse_layers(layers: Any = None, mode: str | None = None) -> tuple[LayerSpec, ...]:
    """
    Parse a ``layers`` list (or a preset name) into :class:`LayerSpec` entries.

    Parameters
    ----------
    layers
        ``None``/empty: the preset ``mode``; a preset name (``'occ_sdf'``); a comma-separated
        string (``'penetration, obstacles, keepout:max:2'``); or a sequence of strings,
        mappings or :class:`LayerSpec`.
    mode
        Preset used when ``layers`` is empty.

    Raises
    ------
    ConfigError
        Unknown preset, malformed entry, unknown layer, duplicate layer.

    """
    if isinstance(layers, str):
        text = layers.strip()
        if text in PRESETS:
            layers = PRESETS[text]
        else:
            layers = [p for p in text.split(',') if p.strip()]
    entries = list(layers or ())
    if len(entries) == 1 and isinstance(entries[0], str) and entries[0].strip() in PRESETS:
        entries = list(PRESETS[entries[0].strip()])
    if not entries:
        if mode is None:
            raise ConfigError('an empty layers list needs a mode (preset)')
        if mode not in PRESETS:
            raise ConfigError(f'cost mode must be one of {tuple(PRESETS)}, got {mode!r}')
        entries = list(PRESETS[mode])
    specs = tuple(_parse_one(e, i) for i, e in enumerate(entries))
    names = [s.name for s in specs]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f'layers: {", ".join(dup)} listed twice')
    for s in specs:
        layer_class(s.name, s.module)   # unknown names fail here, with the available list
    return specs


def preset_of(specs: Sequence[LayerSpec]) -> str | None:
    """Return the preset the specs equal (default rules and weights, no options) or ``None``."""
    for preset, names in PRESETS.items():
        if len(specs) == len(names) and all(
                s.name == n and s.rule in (None, layer_class(n).default_rule)
                and s.weight == 1.0 and not s.options for s, n in zip(specs, names)):
            return preset
    return None


def layers_label(specs: Sequence[LayerSpec]) -> str:
    """Return the comma-separated string form of ``specs`` (see :meth:`LayerSpec.label`)."""
    return ','.join(s.label() for s in specs)


class Layer:
    """
    Base of every cost layer.

    A subclass sets the class attributes below, implements :meth:`compute` and is decorated
    with :func:`register`.

    Attributes
    ----------
    name
        Registry name (the module ``layers/<name>.py`` for the built-ins).
    default_rule
        Rule used when the ``layers`` entry gives none.
    inputs
        Context inputs the values depend on (``'H'``, ``'obstacles'``, ``'keepout'``, ...);
        the layer is current while the context's versions of these are the ones it saw.
    options
        Names of the layer-specific options it accepts (others are a ConfigError).
    array_name
        Name of its values in :class:`~hacoll_ros.core.maps.cost_layers.CostLayers` (the arrays of
        COST.npz), for layers that have one.

    """

    name: ClassVar[str] = ''
    default_rule: ClassVar[str] = 'add'
    inputs: ClassVar[tuple[str, ...]] = ()
    options: ClassVar[tuple[str, ...]] = ()
    array_name: ClassVar[str | None] = None

    def __init__(self, spec: LayerSpec | None = None) -> None:
        spec = spec or LayerSpec(self.name)
        unknown = sorted(set(spec.options) - set(self.options))
        if unknown:
            raise ConfigError(f'layer {self.name}: unknown options {unknown}; accepted: '
                              f'{list(self.options) or "none"}')
        self.spec = spec
        self.rule: str = spec.rule or self.default_rule
        self.weight: float = spec.weight
        self.values: np.ndarray | None = None
        self.known: np.ndarray | None = None
        self.updates = 0
        self._seen: tuple | None = None
        self.configure(spec.options)

    def configure(self, options: Mapping[str, Any]) -> None:
        """Read the layer-specific options (already checked against ``options``)."""

    def compute(self, ctx: Any) -> np.ndarray | tuple[np.ndarray, np.ndarray | None]:
        """Return the values on ``ctx.grid`` (or ``(values, known mask)``); subclasses."""
        raise NotImplementedError

    def _stamp(self, ctx: Any) -> tuple:
        return tuple((k, ctx.version(k)) for k in self.inputs)

    def is_current(self, ctx: Any) -> bool:
        """Return True when the values are those of ``ctx``'s current inputs."""
        return self.values is not None and self._seen == self._stamp(ctx)

    def update(self, ctx: Any) -> bool:
        """Recompute the values unless current; returns True when they were recomputed."""
        if self.is_current(ctx):
            return False
        out = self.compute(ctx)
        values, known = out if isinstance(out, tuple) else (out, None)
        values = np.asarray(ctx.grid.check_array(values, f'layer {self.name}'), dtype=float)
        if not np.all(np.isfinite(values)):
            raise ConfigError(f'layer {self.name} produced non-finite values')
        if known is not None:
            known = np.asarray(ctx.grid.check_array(known, f'layer {self.name} mask'),
                               dtype=bool)
        self.values, self.known = values, known
        self._seen = self._stamp(ctx)
        self.updates += 1
        return True

    def contribution(self) -> tuple[str, float, np.ndarray, np.ndarray | None]:
        """Return ``(rule, weight, values, known)`` for :func:`combine`."""
        if self.values is None:
            raise ConfigError(f'layer {self.name} has no values yet (update it first)')
        return self.rule, self.weight, self.values, self.known


def make_layers(specs: Iterable[LayerSpec]) -> list[Layer]:
    """Instantiate the layers of ``specs`` (from :func:`parse_layers`), in order."""
    return [layer_class(s.name, s.module)(s) for s in specs]


def combine(contributions: Iterable[tuple[str, float, np.ndarray, np.ndarray | None]],
            shape: tuple[int, ...]) -> np.ndarray:
    """
    Combine layer contributions into the master cost: the one place the cost is built.

    Parameters
    ----------
    contributions
        ``(rule, weight, values, known)`` in order (``known`` ``None`` = every voxel).
    shape
        Grid shape.

    Returns
    -------
    numpy.ndarray
        float64 master cost; zeros where no layer contributes. A weight of 1 multiplies
        nothing, so ``add`` of two layers gives exactly ``a + b``.

    """
    master = np.zeros(shape, dtype=np.float64)
    for rule, weight, values, known in contributions:
        v = np.asarray(values, dtype=np.float64)
        if v.shape != tuple(shape):
            raise ConfigError(f'layer values of shape {v.shape} on a grid of shape {shape}')
        if weight != 1.0:
            v = v * weight
        if rule == 'add':
            if known is None:
                master += v
            else:
                master += np.where(known, v, 0.0)
        elif rule == 'max':
            if known is None:
                np.maximum(master, v, out=master)
            else:
                np.maximum(master, np.where(known, v, -np.inf), out=master)
        elif rule == 'overwrite':
            if known is None:
                master[...] = v
            else:
                master[known] = v[known]
        else:
            raise ConfigError(f'combination rule must be one of {RULES}, got {rule!r}')
    return master
