"""``ici_selfcalib_managed``: the ``ici_selfcalib`` node as a managed (lifecycle) node.

The same node (:class:`~ici_selfcalib.node.SelfCalibrationNode`: name,
parameters, topics, services), driven through the standard lifecycle
(``<node>/change_state``, as ``ros2 lifecycle set`` or ``ici-bringup --managed``
call it):

* configure: validates the parameters (``source``, image size, features, ...:
  read here, and settable until then), creates the session, topics, services,
  diagnostics and worker threads, and takes up the calibration saved at
  ``camera_info_url`` / ``output_yaml``; a refusal logs ``configure failed: REASON``
  and leaves the node unconfigured, to be configured again once fixed;
* activate: input is tracked and calibrated, ``camera_info`` published (the
  latest one, e.g. the saved calibration, at once);
* deactivate: input is dropped and counted (diagnostics say so), nothing is published;
* cleanup: stops the workers, destroys the topics, services and timers and
  forgets the session;
* shutdown: as cleanup, from any state.
"""

from __future__ import annotations

import sys

from ici_msgs_shim.lifecycle import ManagedNode
from ici_msgs_shim.runner import run_node
from ici_selfcalib.node import SelfCalibrationNode


class ManagedSelfCalibrationNode(ManagedNode, SelfCalibrationNode):
    """:class:`SelfCalibrationNode` with its configuration and activity in the lifecycle's transitions."""


def main(argv: list[str] | None = None) -> int:
    return run_node(ManagedSelfCalibrationNode, 'ici_selfcalib_managed', argv, description=__doc__)


if __name__ == '__main__':
    sys.exit(main())
