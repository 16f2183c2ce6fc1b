"""python -m coordinator.reference: write every generated page of the docs."""

from pathlib import Path

from coordinator.reference import layout

root = Path(__file__).resolve().parents[2]
(root / layout.PAGE).write_text(layout.render(root))
print(f"wrote {layout.PAGE}")
