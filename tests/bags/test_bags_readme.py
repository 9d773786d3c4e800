"""bags/README.md lists every committed bag with the command that remakes it."""

import shlex
from pathlib import Path

from ici_msgs_shim.bagio import bag_info
from ici_msgs_shim.recording import map_yaml_path

BAGS = Path(__file__).resolve().parents[2] / 'bags'


def test_every_bag_is_listed_with_its_remake_command() -> None:
    readme = (BAGS / 'README.md').read_text()
    bags = sorted(p.parent for p in BAGS.glob('*/metadata.yaml'))
    assert len(bags) >= 5
    for bag in bags:
        assert f'| `{bag.name}` |' in readme, f'{bag.name} is not in bags/README.md'
        recorded = [a for a in shlex.split(bag_info(bag).custom_data['ici.command']) if a != '--force']
        row = next(line for line in readme.splitlines() if line.startswith(f'| `{bag.name}` |'))
        listed = shlex.split(row.rsplit('`', 2)[-2])  # the last code span of the row
        assert listed == recorded, f'{bag.name}: README says {listed}, the bag was made by {recorded}'
        if '/landmarks' in {t.name for t in bag_info(bag).topics}:  # image bags carry no landmarks, no map
            assert map_yaml_path(bag).is_file()


def test_committed_bags_stay_small() -> None:
    total = sum(f.stat().st_size for f in BAGS.rglob('*') if f.is_file())
    # the fountain_p11 image bag is 4.2 MiB of it (11 mono8 images, 768x512); the track bags ~2 MiB (the
    # largest: walk 0.7 MiB, synthetic_hold_zoom_hold 0.4 MiB)
    assert total < 7 * 2**20, f'bags/ holds {total / 2**20:.1f} MiB; keep it to a few MB'
