"""The release preview: what a running mission's formation becomes without some UAVs (CONTROL_SPEC §9, DESIGN §5).

:func:`release_preview` runs :func:`server.formation.preview.preview_removal` (the re-plan's own
:func:`~server.formation.replan.new_formation`, so the preview and the re-plan cannot disagree) as
a job on the manager thread and answers it JSON-ready: the survivors' slot order, theta_d, each
survivor's neighbours and whether its assignment would change, the information graph
(:meth:`sim_core.graph.InformationGraph.as_dict`: adjacency, Laplacian, eigenvalues, spanning tree)
and the predicted spacing convergence from the survivors' positions now
(:func:`server.services.convergence.predicted_convergence`; from the spec's start positions when
one survivor has not reported a position). The mission is not changed. Angles in radians (and
degrees where named), positions ENU metres, times mission seconds counted from the preview.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from server.formation.preview import RemovalPreview, preview_removal
from server.formation.replan import differs
from server.services.convergence import predicted_convergence
from server.services.jobs import ManagerJobs
from sim_core.formation import SlotPlan, graph_of

__all__ = ["preview_detail", "release_preview"]


async def release_preview(jobs: ManagerJobs, mission_id: str, uav_ids: Sequence[str]) -> dict[str, Any]:
    """The preview of releasing ``uav_ids`` from running mission ``mission_id`` (module docstring).

    ``MissionNotFound``, ``InvalidState`` (not running) or ``InvalidValue`` (an id not in its
    formation); nothing is sent to any UAV. Called by
    :meth:`server.services.missions.MissionService.release_preview`, which checks the id first.
    """
    manager = jobs.manager

    def job() -> tuple[RemovalPreview, dict[str, SlotPlan]]:
        m = manager.get(mission_id)
        preview = preview_removal(manager.registry, m, uav_ids, manager.clock.wall_ns())
        return preview, {p.uav_id: p for p in m.plans}

    preview, before = await jobs.run(job)
    return preview_detail(preview, before)


def preview_detail(p: RemovalPreview, before: Mapping[str, SlotPlan]) -> dict[str, Any]:
    """``p`` JSON-ready (``ReleasePreviewOut``); ``before``: the mission's plans by UAV id when it was made."""
    out: dict[str, Any] = {
        "mission_id": p.mission_id,
        "plan_version": p.version,
        "removed": list(p.removed),
        "outcome": p.outcome,
        "error": p.error,
        "t_s": p.t_s,
        "slot_ids": [],
        "theta_d_rad": None,
        "theta_d_deg": None,
        "plans": [],
        "graph": None,
        "predicted_convergence": None,
        "prediction_from": None,
    }
    f = p.formation
    if f is None:
        return out
    theta_d = f.plans[0].spacing_rad
    if p.positions_m is not None:
        prediction = predicted_convergence(f.spec, positions_m=p.positions_m, target_m=p.target_m)
        source = "current positions"
    else:
        prediction = predicted_convergence(f.spec)
        source = "spec start positions"
    out.update(
        slot_ids=list(f.slot_ids),
        theta_d_rad=theta_d,
        theta_d_deg=math.degrees(theta_d),
        plans=[
            {
                "uav_id": q.uav_id,
                "slot": q.slot,
                "neighbour_ids": list(q.neighbour_ids),
                "changes": differs(before.get(q.uav_id), q),
            }
            for q in f.plans
        ],
        graph=graph_of(f.spec.architecture, f.slot_ids).as_dict(),
        predicted_convergence=prediction,
        prediction_from=source if prediction is not None else None,
    )
    return out
