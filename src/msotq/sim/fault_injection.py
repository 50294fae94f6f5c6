"""Fault injection into the simulated world: the target vanishing from every sensor."""

from __future__ import annotations

import pybullet as pb

from msotq.sim.raycast import EmbreeCaster
from msotq.sim.robots import ALL_GROUPS, TARGET_GROUP


class TargetHider:
    """Hides the target from every sensor (rendering and rays) while `set_hidden(True)`."""

    def __init__(self, client: int, body_id: int, embree_casters: tuple[EmbreeCaster, ...] = ()) -> None:
        self.client, self.body_id, self.embree_casters = client, body_id, embree_casters
        self.hidden = False
        self._rgba = {row[1]: row[7] for row in pb.getVisualShapeData(body_id, physicsClientId=client)}
        self._links = list(range(-1, pb.getNumJoints(body_id, physicsClientId=client)))

    def set_hidden(self, hidden: bool) -> None:
        if hidden == self.hidden:
            return
        for link in self._links:
            # Group 0 matches no ray mask; the target is moved kinematically, so physics is unaffected.
            pb.setCollisionFilterGroupMask(self.body_id, link, 0 if hidden else TARGET_GROUP, ALL_GROUPS,
                                           physicsClientId=self.client)
            rgba = self._rgba.get(link, (1, 1, 1, 1))
            pb.changeVisualShape(self.body_id, link, rgbaColor=[rgba[0], rgba[1], rgba[2], 0.0 if hidden else rgba[3]],
                                 physicsClientId=self.client)
        for caster in self.embree_casters:
            (caster.hidden.add if hidden else caster.hidden.discard)(self.body_id)
        self.hidden = hidden
