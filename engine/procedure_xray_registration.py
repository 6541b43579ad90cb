"""The procedure's "Register from X-rays": when, with which shots, from where; the search on a
worker of its own; the surgeon's accept or reject.

**When** (``ProcedureState.allowed["register_xray"]``): once an AP and an inlet shot are
accepted (either side: they are bilateral), or else any two accepted shots whose beams are
at least ``MIN_SPREAD_DEG`` apart (``engine.xray_registration_start.choose_shots``); every
shot used anchored (``T_P_source``) and unflagged
(``overlay_ok``: no marker moved or went stale at the exposure); hunting shots only (a
verification shot holds the K-wire, which the CT lacks); never while drilling (the
overlays must not change under the drill), while a run is going or while its result waits
for the surgeon's accept or reject. With AP and inlet those
two are used (the active side's first), else the pair that spans the widest angle.

**From where**: :func:`engine.xray_registration_start.best_start` — the registration in
use, else the last one the session recorded, else the coarse start from the standard views.

**The run** (thread "xray-registration", never the GUI, engine or procedure thread): each
shot becomes an ``XrayShot`` (its −ln I attenuation image, its field-of-view circle, its
``T_P_source``); ``register_xray`` searches with ``cfg.registration_xray`` on
``threads.numba`` threads and ``drr.backend``, publishing :class:`XrayRegistrationProgress`
at most 10 times a second (the search's throttle, on a real clock: ``compute_clock``) and
checking the cancel flag before every evaluation; then the review images of each shot
(``engine.xray_registration_review``) are made on the same thread. The procedure hears the
end (``ended(run)``, which queues ``_xray_registration_ended`` on its thread), publishes the
:class:`XrayRegistrationEvent` ("done", "failed", "cancelled") and the state.

**Accept / reject.** ``accept_xray_registration`` sets ``registration`` (method "xray"; the
facts: similarity overall and per shot, seconds, evaluations, the shot ids and views, the
start and how it was found, the trust verdict, the search's configuration) — the procedure
journals it as every registration change, the engine restarts the DRR preview, guidance and
the shots' 3D frusta follow. ``reject_xray_registration`` drops the result and keeps the
registration in use. A result the trust checks refused is shown (with its reasons, so the
surgeon sees why) but cannot be accepted, and there is **no override**: a registration is
what every later overlay, DRR and guidance rests on, a wrong one looks plausible on an
overlay, and checks that can be clicked through under time pressure become advisory; a
refusal costs the conventional fluoroscopic workflow, which the surgeon can always go on
with. Better shots or a closer start are the remedy. Every outcome that sets nothing
(rejected, refused and rejected, cancelled, failed) is journaled too
(``session.note_xray_registration``), so an attempt is never lost.

Procedure-thread methods: ``allowed``, ``do``, ``stop``; ``publish`` is called on the
worker (progress) and the procedure thread (everything else).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from types import MappingProxyType
from typing import Callable, Mapping, Optional

import numpy as np

from engine.events import ro
from engine.geometry import GeometryError, RigidTransform
from engine.workflow_model import VIEW_NAMES, VIEWS
from engine.xray_registration_events import XrayRegistrationEvent, XrayRegistrationProgress
from engine.xray_registration_start import choose_shots
from engine import thread_priority

log = logging.getLogger(__name__)

ACTIONS = ("register_xray", "cancel_xray_registration", "accept_xray_registration", "reject_xray_registration",
           "_xray_registration_ended")
ENDED = "_xray_registration_ended"


@dataclasses.dataclass
class Run:
    """One registration: its inputs, status, and result (written by the worker, then read)."""

    n: int
    shots: list
    start: object                      # StartGuess
    status: str = "running"            # set on the procedure thread only
    outcome: str = ""                  # the worker's: done | cancelled | failed
    result: object = None              # XrayRegistrationResult
    reviews: tuple = ()
    message: str = ""
    cancel: threading.Event = dataclasses.field(default_factory=threading.Event)


class XrayRegistrationLive:
    """``cfg`` (registration_xray, threads, drr, display, carm, guidance), ``ct`` the
    session's LoadedCT (its volume; None: nothing to register, every action refused),
    ``registration`` its owner, ``session`` (journal: procedure thread only), ``publish``,
    ``ended(run)`` (called on the worker when a run ends: the procedure queues
    ``_xray_registration_ended``), ``plans()`` the plans in use (side -> entry, target; the
    coarse start's view centres on a CT other than the phantom; default: the CT's)."""

    def __init__(self, cfg, ct, registration, session, publish: Callable, ended: Callable[[int], None],
                 plans: Optional[Callable[[], Mapping]] = None, clock: Callable[[], float] = time.monotonic, *,
                 compute_clock: Callable[[], float] = time.monotonic):
        self.cfg, self.ct, self.registration, self.session = cfg, ct, registration, session
        self._publish, self._ended, self.clock, self.compute_clock = publish, ended, clock, compute_clock
        self.plans = plans or (lambda: ct.plans)
        self._runs = 0
        self.run: Optional[Run] = None
        self._thread: Optional[threading.Thread] = None

    # -- the procedure thread -----------------------------------------------------------
    def allowed_now(self, wf, shots: Mapping) -> dict:
        """``allowed`` in the workflow ``wf`` (``engine.workflow_model.Workflow``) as it is now."""
        return self.allowed(*_context(wf, shots))

    def do_now(self, action: str, arg, wf, shots: Mapping) -> Optional[tuple]:
        """``do`` in the workflow ``wf`` as it is now; its message is published too."""
        said = self.do(action, arg, *_context(wf, shots))
        if said:
            from engine.procedure_events import MessageEvent

            self._publish(MessageEvent(self.clock(), *said))
        return said

    def allowed(self, side, accepted: Mapping, shots: Mapping, drilling: bool) -> dict:
        """action -> (ok, reason) for the four actions (module doc)."""
        if self.ct is None:
            return {a: (False, "no CT loaded: nothing to register") for a in ACTIONS if a != ENDED}
        run = self.run
        status = run.status if run else None
        if status == "running":
            start = (False, "a registration from X-rays is running")
        elif status == "done":
            start = (False, "accept or reject the last result first")
        elif drilling:
            start = (False, "not while drilling: the overlays must not change under the drill")
        else:
            chosen, why = choose_shots(side, accepted, shots)
            start = (bool(chosen), why)
        done = status == "done"
        trusted = done and run.result.accepted
        if not done:
            accept = (False, "no registration result to accept")
        elif not trusted:
            accept = (False, f"the trust checks refused it ({run.result.reasons[0]}): it cannot be used; "
                             "reject it, then retake a shot or start closer")
        else:
            accept = (True, "")
        return {"register_xray": start,
                "cancel_xray_registration": (True, "") if status == "running" else
                (False, "no registration from X-rays is running"),
                "accept_xray_registration": accept,
                "reject_xray_registration": (True, "") if done else (False, "no registration result to reject")}

    def do(self, action: str, arg, side, accepted: Mapping, shots: Mapping, drilling: bool) -> Optional[tuple]:
        """Carry out ``action`` (``ACTIONS``); returns (level, message) for the operator or None."""
        if action == ENDED:
            return self._on_ended(arg)
        ok, why = self.allowed(side, accepted, shots, drilling).get(action, (False, "unknown action"))
        if not ok:
            return "warn", why
        if action == "register_xray":
            return self._start(choose_shots(side, accepted, shots)[0])
        run = self.run
        if action == "cancel_xray_registration":
            run.cancel.set()
            return "info", "cancelling the registration from X-rays"
        if action == "accept_xray_registration":
            run.status = "accepted"
            self.registration.set(run.result.T_P_Pre, "xray", self._details(run))
            self._publish(self._event(run, "accepted: the DRR preview and guidance now use it"))
            return "info", f"registered from X-rays (similarity {run.result.similarity:.3f})"
        run.status = "rejected"
        self._journal(run, "rejected" if run.result.accepted else "refused")
        self._publish(self._event(run, "rejected: the registration in use is kept"))
        return "info", "registration from X-rays rejected; the registration in use is kept"

    def prompt(self, side, step, view_state, allowed: Mapping) -> Optional[str]:
        """The header's next thing to do while registering from X-rays matters (None: the
        workflow's own): a run going or waiting for a decision; no registration yet."""
        status = self.run.status if self.run else None
        if self.ct is None:
            return None
        if status == "running":
            return "Registering from X-rays — its window shows the progress"
        if status == "done":
            return "Check the registration's overlays in its window, then Accept or Reject"
        if side is None or self.registration.get().known:
            return None
        if allowed.get("register_xray", (False,))[0]:
            return "Not registered: press Register from X-rays (AP and inlet accepted)"
        if step in VIEWS and view_state == "hunting":
            return f"Not registered (no DRR): find the {VIEW_NAMES[step]} view with X-rays, then Capture"
        return None

    def stop(self, timeout: float = 5.0) -> bool:
        """Cancel a run and join its thread."""
        if self.run is not None:
            self.run.cancel.set()
        t = self._thread
        if t is None:
            return True
        t.join(timeout)
        return not t.is_alive()

    def _start(self, chosen: list) -> tuple:
        from engine.guidance import view_centres
        from engine.xray_registration_start import best_start, view_rays

        plans = self.plans()
        centres = view_centres(plans, self.ct.volume.center_lps(), self.cfg.ct.path == "phantom")
        rays = view_rays(chosen, plans, centres, self.cfg.guidance)
        try:
            start = best_start(self.registration.get(), getattr(self.session, "registrations", []), rays,
                               self.cfg.carm.source_to_isocenter_mm)
        except GeometryError as exc:
            return "warn", f"no start for the registration from X-rays: {exc}"
        if self._thread is not None:
            self._thread.join()                    # the last run's thread has ended (status set)
        self._runs += 1
        run = Run(self._runs, chosen, start)
        self.run = run
        self._publish(self._event(run, f"registering with {len(chosen)} shots, {start.text}"))
        self._thread = threading.Thread(target=self._work, args=(run,), name="xray-registration", daemon=True)
        self._thread.start()
        return "info", f"registering from X-rays ({start.text})"

    def _on_ended(self, n) -> Optional[tuple]:
        run = self.run
        if run is None or run.n != n:
            return None
        run.status = run.outcome
        self._publish(self._event(run, run.message))
        if run.status in ("failed", "cancelled"):
            self._journal(run, run.status)
            return ("warn" if run.status == "failed" else "info"), f"registration from X-rays {run.message}"
        return "info", f"registration from X-rays {run.message}: check its overlays, then accept or reject"

    # -- the worker ---------------------------------------------------------------------
    def _work(self, run: Run) -> None:
        thread_priority.background()          # yield the cores to the GUI and tracking threads
        from engine.registration_xray import RegistrationCancelled, register_xray

        try:
            xs = [xray_shot(ev) for ev in run.shots]
            res = register_xray(self.ct.volume, xs, run.start.T_P_Pre, self.cfg.registration_xray,
                                threads=self.cfg.threads.numba, backend=self.cfg.drr.backend,
                                progress=lambda p: self._progress(run, p), cancel=run.cancel.is_set,
                                clock=self.compute_clock)
            run.reviews = self._reviews(run, xs, res)
            run.result = res
            run.message = (f"done in {res.seconds:.1f} s: similarity {res.similarity:.3f}, "
                           + ("trusted" if res.accepted else "refused: " + "; ".join(res.reasons)))
            run.outcome = "done"
        except RegistrationCancelled:
            run.outcome, run.message = "cancelled", "cancelled"
        except Exception as exc:       # GeometryError (a shot unusable), MemoryError, a bug: never a dead worker
            log.exception("registration from X-rays failed")
            run.outcome, run.message = "failed", f"failed: {type(exc).__name__}: {exc}"
        self._ended(run.n)

    def _progress(self, run: Run, p) -> None:
        self._publish(XrayRegistrationProgress(self.clock(), run.n, p.stage, float(p.fraction), float(p.similarity),
                                               int(p.evaluations)))

    def _reviews(self, run: Run, xs, res) -> tuple:
        from engine.drr.projector import Projector
        from engine.xray_registration_review import review_shot

        with Projector(self.ct.volume, backend=self.cfg.drr.backend, threads=self.cfg.threads.numba,
                       mode="mono") as proj:
            return tuple(review_shot(proj, x, ev.view, res.T_P_Pre, s.similarity, s.disagreement_mm,
                                     display=self.cfg.display, bone_dark=self.cfg.drr.bone_dark,
                                     sdd_mm=self.cfg.carm.sdd_mm)
                         for x, ev, s in zip(xs, run.shots, res.shots))

    # -- events and journal ---------------------------------------------------------------
    def _event(self, run: Run, message: str) -> XrayRegistrationEvent:
        res = run.result
        common = dict(shot_ids=tuple(e.shot_id for e in run.shots), start=run.start.method,
                      start_text=run.start.text, message=message)
        if res is None:
            return XrayRegistrationEvent(self.clock(), run.n, run.status, **common)
        return XrayRegistrationEvent(self.clock(), run.n, run.status, trusted=res.accepted, reasons=res.reasons,
                                     similarity=res.similarity, seconds=res.seconds, moved_mm=res.moved_mm,
                                     T_P_Pre=ro(res.T_P_Pre.matrix), reviews=run.reviews,
                                     details=MappingProxyType(self._details(run)), **common)

    def _details(self, run: Run) -> dict:
        """The journal's facts of a run: its inputs (shots, start, configuration) and result."""
        d = {"run": run.n, "shot_ids": [e.shot_id for e in run.shots],
             "views": {e.shot_id: e.view for e in run.shots},
             "start": {"method": run.start.method, "text": run.start.text,
                       "T_P_Pre": run.start.T_P_Pre.to_list(), **dict(run.start.facts)},
             "config": dataclasses.asdict(self.cfg.registration_xray)}
        if run.result is not None:
            r = run.result.to_dict()
            for k in ("schema", "method", "T_P_Pre", "T_P_Pre_init"):
                r.pop(k, None)
            r["trusted"] = r.pop("accepted")
            d.update(r)
        return d

    def _journal(self, run: Run, outcome: str) -> None:
        from engine.session_store import SessionWriteError

        details = self._details(run)
        if run.result is not None:
            details["T_P_Pre"] = run.result.T_P_Pre.to_list()
        try:
            self.session.note_xray_registration(outcome, details)
        except SessionWriteError as exc:
            self._publish_error(f"the registration attempt was not journaled: {exc}")

    def _publish_error(self, text: str) -> None:
        from engine.procedure_events import MessageEvent

        self._publish(MessageEvent(self.clock(), "error", text))


def _context(wf, shots: Mapping) -> tuple:
    """(active side, side -> view -> accepted shot id, shots, drilling) of a workflow now."""
    side = wf.side()
    return wf.active, {s: wf.sides[s].accepted for s in wf.sides}, shots, bool(side and side.drill == "drilling")


def xray_shot(ev):
    """The ``XrayShot`` of a ShotEvent: the attenuation image (−ln I, bone bright), its
    field of view (``fov_circle_px``; every pixel when the source recorded none), ``K``,
    ``T_P_source``."""
    from engine.registration_xray import XrayShot
    from engine.xray.source import fov_mask

    circle = getattr(ev, "fov_circle_px", None)
    mask = fov_mask(np.shape(ev.image), tuple(circle)) if circle is not None else None
    return XrayShot(ev.shot_id, ev.image, ev.K, RigidTransform(np.asarray(ev.T_P_source, float)),
                    kind="attenuation", mask=mask)
