"""The reproduction report: rows, experiment registry, writers."""

from .rows import Row as Row, HELD_OUT as HELD_OUT, compare as compare
from .registry import (
    experiment as experiment,
    Context as Context,
    registered as registered,
    load_experiments as load_experiments,
    run_experiments as run_experiments,
)
from .render import (
    write_report as write_report,
    figure_style as figure_style,
    figure_layout_problems as figure_layout_problems,
)
