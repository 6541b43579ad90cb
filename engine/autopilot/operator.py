"""The operator interface the autopilot's procedure script drives — headless or in the console.

The script (``engine.autopilot.script``) never touches the session or the workflow: it
presses workflow buttons through :meth:`Operator.act`, reads what the console would show
(:meth:`state`, :meth:`preview`, :meth:`shot`, :meth:`tracked`), moves the simulated OR's
C-arm and cannula through ``sim_or`` (the assistant's and the surgeon's hands), and lets
modelled time pass with :meth:`elapse`.

Implementations:

- ``engine.autopilot.headless.HeadlessOperator`` — ``act`` is ``procedure.do(...)`` then
  ``procedure.wait_until_idle()``; time is a :class:`~engine.autopilot.headless.ManualClock`
  that ``elapse`` advances in steps, letting the engine thread catch up after each.
- A console operator (later, in ``console/``) — ``act`` clicks the console's button for the
  action (``QTest.mouseClick`` on the workflow bar's Capture / Accept / Reject / Next /
  Start drilling / Drilling done buttons; the side and view selectors for ``select_side``
  and ``select_view``), then processes Qt events until the bridge delivers the next
  ProcedureState; ``state`` / ``preview`` / ``shot`` return what the bridge last delivered
  (ProcedureState, PreviewFrameEvent, ShotEvent); ``tracked`` reads the stack's watchdog.
  Time, best: build the console's stack on a ``ManualClock`` too and make ``elapse``
  advance it in the same steps, processing Qt events (``QTest.qWait`` of a few ms) after
  each until the engine is idle — the run is then as fast and reproducible as the headless
  one and a screenshot can be taken after each ``act``. (With the real clock ``elapse``
  would have to wait the modelled seconds.) The same script then runs unchanged.

``act`` raises :class:`AutopilotError` when the action is refused or not handled in time;
the script checks ``state().allowed`` first, as a user looks at the enabled buttons.
"""

from __future__ import annotations

from typing import Optional, Protocol

import numpy as np

from engine.geometry import RigidTransform
from engine.kinematics import Tool


class AutopilotError(Exception):
    """The simulated procedure cannot go on (``reason``: one line; e.g. a view not found in
    the allowed number of moves, an action refused, the engine not answering)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


class Operator(Protocol):
    """What the procedure script needs of whoever runs the procedure.

    Attributes: ``sim_or`` (the simulated OR: ``set_carm``, ``aim_carm``, ``set_tool_pose``,
    ``carm_joints``, ...), ``tool`` (the cannula's calibration), ``preview_K`` (intrinsics
    of a still preview frame, px). Methods may block; call them from one thread (the
    script's). Times are seconds on the stack's clock.
    """

    sim_or: object
    tool: Tool
    preview_K: np.ndarray

    def act(self, action: str, arg=None):
        """Press the button for ``action`` (``capture``, ``accept``, ``reject``, ``next``,
        ``start_drilling``, ``drilling_done``, ``select_side``, ``select_view``, ...) with
        its argument (a side or a view) and return the ProcedureState once it was handled."""

    def state(self):
        """The latest ProcedureState (side, step, view_state, allowed, pending, ...)."""

    def now(self) -> float:
        """The stack's clock (s)."""

    def elapse(self, seconds: float) -> None:
        """Let ``seconds`` of modelled time pass (the tracker, preview and timers run on)."""

    def preview(self):
        """The PreviewFrameEvent on screen now if it is a still one (full quality: the
        C-arm and patient at rest), else None (moving, or the still frame not rendered yet).
        The engine renders a new still only when the pose drifted beyond its re-render
        tolerance, so after a tiny move the still on screen may be the previous rest's."""

    def guidance(self):
        """The GuidanceEvent on screen now (view guidance: the move left per C-arm joint,
        reached or not), or None. Optional: a script run on an operator without it hunts
        the views unguided."""

    def registered(self) -> bool:
        """Whether the CT is registered to the patient marker now. Optional: without it the
        script takes the CT as registered."""

    def xray_registration(self):
        """The "Register from X-rays" run on screen (its last ``XrayRegistrationEvent``) or None."""

    def wait_xray_registration(self, timeout_s: float = 300.0):
        """Wait in real time (the clock stands still) until the run started last has ended;
        its event. Only needed with ``registration.state: unknown``."""

    def shot(self, shot_id: str):
        """The ShotEvent of a recorded shot (image, K, T_P_source, T_pre_source, ...), or None."""

    def tracked(self, role: str) -> Optional[RigidTransform]:
        """The live tracked pose ``T_S_<role>`` of ``carm`` / ``patient`` / ``tool``, or None
        while that marker is not ``ok``."""
