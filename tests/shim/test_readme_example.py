"""The worked example in ici_msgs_shim/README.md runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / 'ici_msgs_shim' / 'README.md'


def test_worked_example_runs() -> None:
    blocks = re.findall(r'```python\n(.*?)```', README.read_text(), flags=re.DOTALL)
    assert len(blocks) == 1
    exec(compile(blocks[0], str(README), 'exec'), {})  # noqa: S102 - our own documentation
