"""The approval gate: no plan reaches the robot without an explicit approval of that plan.

An approval is a short token bound to the plan's content hash and to the scene version it
was approved in. The engine bumps the scene version whenever the scene changes (an object
moved, a new scan), which makes every earlier approval stale. Simulated and real robots go
through the same gate.

Tokens are an HMAC of (plan hash, scene version) under the gate's secret: a gate with a
random secret (the default, one per engine session) accepts only tokens it issued; a gate
with a fixed secret (the CLI's two-step "dry run, then ``--approve TOKEN``") recomputes the
same token in a later process. The token proves that someone saw this exact plan in this
scene, not who they were.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from robot_io.plans import Plan

TOKEN_CHARS = 12  # hex characters of a token: short enough to type, 48 bits


class ApprovalError(PermissionError):
    """A plan was refused by the gate; the message says why and what to do."""


@dataclass(frozen=True)
class Approval:
    token: str
    plan_hash: str  # Plan.content_hash() of the approved plan
    scene_version: str  # the scene version the approval was given in
    issued_s: float  # time.time() when issued [s]


class ApprovalGate:
    """Issues and checks approvals; ``scene_version`` names the scene the robot acts in."""

    def __init__(
        self,
        scene_version: str | int = 0,
        *,
        secret: bytes | None = None,
        max_age_s: float | None = None,
        clock: Callable[[], float] = time.time,
    ):
        self._secret = secret if secret is not None else secrets.token_bytes(32)
        self._scene_version = str(scene_version)
        self._max_age_s = max_age_s
        self._clock = clock
        self._issued: dict[str, Approval] = {}
        self._lock = threading.Lock()

    @property
    def scene_version(self) -> str:
        return self._scene_version

    def scene_changed(self, scene_version: str | int | None = None) -> str:
        """Record a scene change (next integer version unless given); every approval expires."""
        with self._lock:
            if scene_version is None:
                try:
                    scene_version = int(self._scene_version) + 1
                except ValueError:
                    scene_version = self._scene_version + "+1"
            self._scene_version = str(scene_version)
            return self._scene_version

    def _token(self, plan_hash: str, scene_version: str) -> str:
        msg = f"{plan_hash}|{scene_version}".encode()
        return hmac.new(self._secret, msg, hashlib.sha256).hexdigest()[:TOKEN_CHARS]

    def issue(self, plan: Plan) -> Approval:
        """The token an operator must give to run ``plan`` in the current scene."""
        with self._lock:
            h = plan.content_hash()
            a = Approval(self._token(h, self._scene_version), h, self._scene_version, self._clock())
            self._issued[a.token] = a
            return a

    def check(self, plan: Plan, token: str | None) -> Approval:
        """The approval that ``token`` gives ``plan`` now; raises :class:`ApprovalError`."""
        if not token:
            raise ApprovalError(
                f"{plan.kind} plan for {plan.target or 'the object'} is not approved: show it "
                "to the operator and pass the token they approve"
            )
        token = token.strip().lower()
        with self._lock:
            h = plan.content_hash()
            version = self._scene_version
            issued = self._issued.get(token)
            if issued is not None:
                if issued.plan_hash != h:
                    raise ApprovalError(
                        f"token {token} approves a different plan (hash {issued.plan_hash[:12]}, "
                        f"this plan {h[:12]}); approve this plan"
                    )
                if issued.scene_version != version:
                    raise ApprovalError(
                        f"token {token} is stale: it was given in scene version "
                        f"{issued.scene_version}, the scene is now at version {version}; "
                        "propose and approve again"
                    )
                approval = issued
            elif hmac.compare_digest(token, self._token(h, version)):
                approval = Approval(token, h, version, self._clock())
            else:
                raise ApprovalError(
                    f"token {token} does not approve this {plan.kind} plan in scene version "
                    f"{version}: the plan or the scene changed since it was approved, or the "
                    "token is mistyped"
                )
            if self._max_age_s is not None and self._clock() - approval.issued_s > self._max_age_s:
                raise ApprovalError(
                    f"token {token} expired ({self._max_age_s:g} s after it was issued); "
                    "approve again"
                )
            return approval
