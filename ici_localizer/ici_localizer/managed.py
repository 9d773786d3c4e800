"""``ici_localizer_managed``: the ``ici_localizer`` node as a managed (lifecycle) node.

The same node (:class:`~ici_localizer.node.LocalizerNode`: name, parameters,
topics), driven through the standard lifecycle (``<node>/change_state``, as
``ros2 lifecycle set`` or ``ici-bringup --managed`` call it):

* configure: validates the parameters, loads ``map_file``, loads the compiled
  kernels and creates the topics, services and diagnostics; a refusal logs
  ``configure failed: REASON`` and leaves the node unconfigured, to be configured
  again once the parameters are fixed (parameters read at start-up by
  ``ici_localizer`` are read here, and can be set until then);
* activate: landmark frames are localized and poses published;
* deactivate: frames are dropped and counted (diagnostics say so), nothing is published;
* cleanup: saves the learned map (with ``learn_landmarks`` and ``map_save_path``),
  then destroys the topics, services and timers and forgets the maps;
* shutdown: as cleanup, from any state.
"""

from __future__ import annotations

import sys

from ici_localizer.node import LocalizerNode
from ici_msgs_shim.lifecycle import ManagedNode
from ici_msgs_shim.runner import run_node


class ManagedLocalizerNode(ManagedNode, LocalizerNode):
    """:class:`LocalizerNode` with its configuration and activity in the lifecycle's transitions."""


def main(argv: list[str] | None = None) -> int:
    return run_node(ManagedLocalizerNode, 'ici_localizer_managed', argv, description=__doc__)


if __name__ == '__main__':
    sys.exit(main())
