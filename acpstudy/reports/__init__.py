"""Reports from a storage: the paper's Table I, ablations, sweeps and figures (``acpstudy export``)."""

from .ablations import ablation_table
from .collect import Collection, MethodResult, SweepResult, collect
from .export import FORMATS, ExportReport, export
from .reeval import reevaluate
from .table import Table, table_one, to_csv, to_latex, to_markdown

__all__ = [
    "FORMATS",
    "Collection",
    "ExportReport",
    "MethodResult",
    "SweepResult",
    "Table",
    "ablation_table",
    "collect",
    "export",
    "reevaluate",
    "table_one",
    "to_csv",
    "to_latex",
    "to_markdown",
]
