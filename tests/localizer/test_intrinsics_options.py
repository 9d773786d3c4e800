"""The unknown_intrinsics options (ici_localizer.intrinsics): each one's parameters, by name and by map."""

import numpy as np
import pytest

from ici_geometry import Intrinsics
from ici_localizer.intrinsics import OPTIONS, intrinsics_model


@pytest.mark.parametrize('option', OPTIONS)
def test_parameter_names_count_the_unknowns_and_the_map_round_trips(option: str) -> None:
    start = Intrinsics(812.0, 812.0, 321.0, 236.0)  # what every option can represent
    model = intrinsics_model(option, (321.0, 236.0) if option == 'f' else None, start if option == 'none' else None)
    assert len(model.parameter_names) == model.count
    assert model.parameter_names == {'fx fy u0 v0': ('fx', 'fy', 'u0', 'v0'), 'f u0 v0': ('f', 'u0', 'v0'),
                                     'f': ('f',), 'none': ()}[option]
    k = model.initial(start)
    np.testing.assert_allclose(model.intrinsics(k).K, start.K, rtol=1e-12)
