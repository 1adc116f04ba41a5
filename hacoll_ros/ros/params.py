"""
Declarative ROS parameters: one table per node, declared with descriptions, validated on set.

Each node lists its parameters once as :class:`ParamSpec` rows (name, default, description,
check) and hands them to a :class:`ParameterTable`. The table

- declares every parameter with a ``ParameterDescriptor`` (description, type, read-only flag,
  constraint text), so ``ros2 param describe`` explains it;
- installs one ``add_on_set_parameters_callback`` that runs the per-parameter checks and an
  optional whole-table check on the values as they would be after the change, and refuses the
  change with the reason when one fails (also for initial values from a parameter file, which
  then make the node fail at start with that reason instead of later);
- accepts integers for float parameters in parameter files and on the command line
  (``publish_rate: 2``), which rclpy alone would refuse;
- keeps the current values in a plain dict and calls ``on_change(changed_names)`` after a
  successful run-time change, so the node rebuilds its options in one place.

A check is a callable ``value -> str | None`` returning the reason for refusing ``value`` or
``None`` to accept it. Helpers below build the common ones.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Callable, Iterable, Mapping, Sequence

from rcl_interfaces.msg import ParameterDescriptor, ParameterType, ParameterValue, \
    SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from hacoll_ros.core.errors import ConfigError

Check = Callable[[Any], 'str | None']

_ARRAY_TYPES = {
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'string_array': ParameterType.PARAMETER_STRING_ARRAY,
    'integer_array': ParameterType.PARAMETER_INTEGER_ARRAY,
    'bool_array': ParameterType.PARAMETER_BOOL_ARRAY,
}
_DECLARE_TYPES = {
    'double_array': Parameter.Type.DOUBLE_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY,
    'integer_array': Parameter.Type.INTEGER_ARRAY,
    'bool_array': Parameter.Type.BOOL_ARRAY,
}
_ARRAY_FIELDS = {
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'double_array_value',
    ParameterType.PARAMETER_STRING_ARRAY: 'string_array_value',
    ParameterType.PARAMETER_INTEGER_ARRAY: 'integer_array_value',
    ParameterType.PARAMETER_BOOL_ARRAY: 'bool_array_value',
}


@dataclass(frozen=True)
class ParamSpec:
    """
    One parameter of a node.

    Parameters
    ----------
    name
        Parameter name.
    default
        Default value; its Python type fixes the parameter type (bool, int, float, str, or a
        tuple/list of one of them). An empty sequence needs ``array_type``.
    description
        What the parameter means, with units.
    check
        ``value -> reason | None``; ``None`` accepts every value of the right type.
    read_only
        True for parameters that only take effect at start (topics, files).
    constraints
        Human-readable constraint text for the descriptor (e.g. ``'> 0'``).
    array_type
        ``'double_array'``, ``'string_array'``, ``'integer_array'`` or ``'bool_array'`` for an
        empty default sequence (declared by type: unset until given a value, read as ``[]``).

    """

    name: str
    default: Any
    description: str
    check: Check | None = None
    read_only: bool = False
    constraints: str = ''
    array_type: str | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise ConfigError('parameter name must not be empty')
        if self.array_type is not None and self.array_type not in _ARRAY_TYPES:
            raise ConfigError(f'parameter {self.name}: unknown array_type {self.array_type!r}')
        if isinstance(self.default, (list, tuple)) and not self.default \
                and self.array_type is None:
            raise ConfigError(f'parameter {self.name}: empty default needs array_type')

    def initial_value(self) -> Any:
        """Return the default as rclpy accepts it (a ``Parameter.Type`` for empty arrays)."""
        if isinstance(self.default, (list, tuple)):
            if not self.default:
                return _DECLARE_TYPES[self.array_type]
            return list(self.default)
        return self.default

    def plain(self, value: Any) -> Any:
        """Return a parameter value as plain Python (``[]`` for an unset array)."""
        if value is None and (self.array_type is not None
                              or isinstance(self.default, (list, tuple))):
            return []
        return _plain(value)


class ParameterTable:
    """
    Declare a node's parameters from a table of :class:`ParamSpec` and validate changes.

    Parameters
    ----------
    node
        The node to declare on.
    specs
        The parameter rows; more can be added later with :meth:`declare` (for defaults that
        depend on earlier parameters, e.g. on the scene file).
    cross_check
        ``values (dict) -> reason | None`` run on the full set of values a change would give
        (only once every parameter of the table has been declared).
    on_change
        Called with the set of changed names after a successful run-time change.

    """

    def __init__(self, node: Node, specs: Sequence[ParamSpec] = (),
                 cross_check: Callable[[Mapping[str, Any]], 'str | None'] | None = None,
                 on_change: Callable[[set], None] | None = None) -> None:
        self._node = node
        self._specs: dict[str, ParamSpec] = {}
        self._values: dict[str, Any] = {}
        self._cross_check = cross_check
        self._on_change = on_change
        self._declaring = False
        node.add_on_set_parameters_callback(self._validate)
        node.add_post_set_parameters_callback(self._apply)
        self.declare(specs)

    # -- declaration ---------------------------------------------------------------------
    def declare(self, specs: Iterable[ParamSpec]) -> None:
        """Declare more parameters; raises ConfigError when an initial value is refused."""
        specs = list(specs)
        for spec in specs:
            if spec.name in self._specs:
                raise ConfigError(f'parameter {spec.name} declared twice')
            self._specs[spec.name] = spec
        self._declaring = True
        try:
            for spec in specs:
                self._widen_override(spec)
                desc = ParameterDescriptor(name=spec.name, description=spec.description,
                                           read_only=spec.read_only,
                                           additional_constraints=spec.constraints)
                try:
                    param = self._node.declare_parameter(spec.name, spec.initial_value(), desc)
                except Exception as exc:  # noqa: BLE001 - rclpy raises several types here
                    raise ConfigError(f'parameter {spec.name}: {exc}') from None
                self._values[spec.name] = spec.plain(param.value)
        finally:
            self._declaring = False
        if self._cross_check is not None:
            reason = self._cross_check(self._values)
            if reason:
                raise ConfigError(f'parameters refused: {reason}')

    def _widen_override(self, spec: ParamSpec) -> None:
        """
        Accept integers given (in a parameter file or on the command line) for a float.

        ``publish_rate: 2`` in YAML is an INTEGER parameter, which rclpy would refuse for a
        DOUBLE parameter; the value is converted before declaration instead.
        """
        overrides = getattr(self._node, '_parameter_overrides', None)
        if not isinstance(overrides, dict) or spec.name not in overrides:
            return
        value = overrides[spec.name].value
        floats = isinstance(spec.default, float) and not isinstance(spec.default, bool)
        float_array = (spec.array_type == 'double_array' or (
            isinstance(spec.default, (list, tuple)) and spec.default
            and all(isinstance(v, float) for v in spec.default)))
        if floats and isinstance(value, int) and not isinstance(value, bool):
            overrides[spec.name] = Parameter(spec.name, value=float(value))
        elif float_array and isinstance(value, (list, tuple)) and value and all(
                isinstance(v, int) and not isinstance(v, bool) for v in value):
            overrides[spec.name] = Parameter(spec.name, value=[float(v) for v in value])

    # -- access --------------------------------------------------------------------------
    def __getitem__(self, name: str) -> Any:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    @property
    def values(self) -> dict:
        """Copy of the current values."""
        return dict(self._values)

    # -- callbacks -----------------------------------------------------------------------
    def _validate(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        for param in params:
            spec = self._specs.get(param.name)
            if spec is None:
                continue  # use_sim_time and other parameters rclpy owns
            if spec.read_only and not self._declaring:
                return SetParametersResult(
                    successful=False, reason=f'{param.name} is read-only (set it at start)')
            value = spec.plain(param.value)
            if spec.check is not None:
                try:
                    reason = spec.check(value)
                except Exception as exc:  # noqa: BLE001 - a check must never crash the node
                    reason = f'check failed: {exc}'
                if reason:
                    return SetParametersResult(
                        successful=False, reason=f'{param.name}={value!r} refused: {reason}')
            candidate[param.name] = value
        if (self._cross_check is not None and not self._declaring
                and all(name in candidate for name in self._specs)):
            try:
                reason = self._cross_check(candidate)
            except Exception as exc:  # noqa: BLE001
                reason = f'check failed: {exc}'
            if reason:
                return SetParametersResult(successful=False, reason=f'refused: {reason}')
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        changed = set()
        for param in params:
            if param.name in self._specs:
                self._values[param.name] = self._specs[param.name].plain(param.value)
                changed.add(param.name)
        if changed and not self._declaring and self._on_change is not None:
            self._on_change(changed)


def _plain(value: Any) -> Any:
    """Parameter value as plain Python (lists instead of arrays)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, ParameterValue):
        field = _ARRAY_FIELDS.get(value.type)
        return list(getattr(value, field)) if field else None
    return list(value)


# -- checks ----------------------------------------------------------------------------------
def one_of(*choices: str) -> Check:
    """Accept only the given strings."""
    def check(value: Any) -> str | None:
        return None if value in choices else f'must be one of {", ".join(choices)}'
    return check


def positive(value: Any) -> str | None:
    """Accept finite numbers > 0."""
    return None if _finite(value) and value > 0 else 'must be a finite number > 0'


def non_negative(value: Any) -> str | None:
    """Accept finite numbers >= 0."""
    return None if _finite(value) and value >= 0 else 'must be a finite number >= 0'


def in_range(lo: float, hi: float) -> Check:
    """Accept finite numbers in [lo, hi]."""
    def check(value: Any) -> str | None:
        return None if _finite(value) and lo <= value <= hi else f'must be in [{lo}, {hi}]'
    return check


def non_empty(value: Any) -> str | None:
    """Accept non-empty strings."""
    return None if isinstance(value, str) and value.strip() else 'must not be empty'


def finite_vector(*lengths: int) -> Check:
    """Accept sequences of finite numbers with one of the given lengths."""
    def check(value: Any) -> str | None:
        if len(value) not in lengths or not all(_finite(v) for v in value):
            want = ' or '.join(str(n) for n in lengths)
            return f'must be {want} finite numbers'
        return None
    return check


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


#: The live bodies' parameters that ``stomp_planner`` and ``costmap_publisher`` share (the same
#: names, defaults and checks; :class:`hacoll_ros.core.maps.layers.live_human.LiveHumanOptions`).
#: ``separation_distance`` and ``prediction_horizon`` mean the same in both too, but each node
#: describes how it uses them.
LIVE_BODY_PARAMS = (
    ParamSpec('staleness_timeout', 0.5, 'a body not seen for this long is dropped, s; a tracker '
              'that sent no frame (not even an empty one) for this long is silent: who is '
              'there is unknown', check=positive, constraints='> 0'),
    ParamSpec('max_skeleton_age', 1.0, 'a human/skeleton frame whose header stamp is older than '
              'this by the node clock is refused (too_old; stamp 0: zero_stamp), s (a 30 Hz '
              'tracker over DDS is a few 10 ms old)', check=positive, constraints='> 0'),
    ParamSpec('max_future_stamp', 0.1, 'a human/skeleton frame stamped more than this after '
              'the node clock is refused (future_stamp): the clock skew allowed between the '
              "tracker's host and this one, s", check=non_negative, constraints='>= 0'),
    ParamSpec('max_human_speed', 2.0, 'upper bound of a measured body speed, m/s',
              check=positive, constraints='> 0'),
    ParamSpec('speed_window', 0.2, 'a body\'s speed is its fastest joint\'s displacement over at '
              'least this long, s (0: between the last two frames, which reads tracking '
              'jitter as speed)', check=non_negative, constraints='>= 0'),
)
