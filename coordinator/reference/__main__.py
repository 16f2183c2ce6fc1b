"""python -m coordinator.reference: write every generated page of the docs, and the performance page's plots."""

from pathlib import Path

from coordinator.reference import PAGES, performance

root = Path(__file__).resolve().parents[2]
for plot in performance.write_plots(root):
    print(f"wrote {plot}")
for page in PAGES:
    (root / page.PAGE).write_text(page.render(root))
    print(f"wrote {page.PAGE}")
