"""``python -m fulcrum_analysis.cli``: the ``fulcrum-analysis`` command of this source tree."""

from fulcrum_analysis.cli import main

main()
