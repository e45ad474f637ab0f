"""What the built-in outer-loop laws read of a formation: a small Protocol, not the loader.

:class:`mavform.scenario.loader.Scenario` satisfies :class:`FormationSpec` (it
is one), but the laws never import the scenario package: the layers run
mavlayer -> mavform.laws -> mavform.scenario, so the laws see only this
shape (the leader's arc, each follower's leader and slot of eq 2, the outer
loop's gains and limits, the avoidance parameters of eq 9-13 and of the
protected law). Any object of this shape flies, a test's own included.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

from mavform.laws.avoidance import AvoidanceConfig
from mavform.laws.formation import OuterLoopConfig


class SlotSpec(Protocol):
    """A follower's desired distances ``(d_f^d, d_l^d)`` to its leader (eq 2), m."""

    @property
    def forward_m(self) -> float:
        """d_f^d, m."""
        ...

    @property
    def lateral_m(self) -> float:
        """d_l^d, m."""
        ...


class LeaderSpec(Protocol):
    """The formation's leader: it flies a fixed arc (speed v_L, turn rate omega_L)."""

    @property
    def sysid(self) -> int:
        """Its system id."""
        ...

    @property
    def speed_mps(self) -> float:
        """v_L, m/s."""
        ...

    @property
    def turn_rate_rps(self) -> float:
        """omega_L, rad/s."""
        ...


class FollowerSpec(Protocol):
    """One follower: keeps ``slot`` relative to ``leader``."""

    @property
    def sysid(self) -> int:
        """Its system id."""
        ...

    @property
    def leader(self) -> int:
        """System id of the vehicle it follows."""
        ...

    @property
    def slot(self) -> SlotSpec:
        """Its slot (eq 2)."""
        ...


class FormationSpec(Protocol):
    """A formation as the built-in laws read it (a :class:`~mavform.scenario.loader.Scenario`)."""

    @property
    def leader(self) -> LeaderSpec:
        """The leader."""
        ...

    @property
    def followers(self) -> Sequence[FollowerSpec]:
        """The followers, in file order."""
        ...

    @property
    def sysids(self) -> tuple[int, ...]:
        """Leader first, then the followers in file order."""
        ...

    @property
    def outer_loop(self) -> OuterLoopConfig:
        """Gains and limits of eq 8 (``[outer_loop]``)."""
        ...

    @property
    def avoidance(self) -> AvoidanceConfig:
        """Eq 9-13 and the protected law (``[avoidance]``)."""
        ...

    def with_avoidance(self, enabled: bool) -> FormationSpec:
        """A copy with avoidance on or off."""
        ...


__all__ = ["FollowerSpec", "FormationSpec", "LeaderSpec", "SlotSpec"]
