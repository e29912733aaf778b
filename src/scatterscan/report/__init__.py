"""Self-contained HTML report of a reconstruction (``scatterscan report``)."""

from __future__ import annotations

__all__ = ["write_report_html", "render_report_html", "write_report", "ReportFiles"]


def __getattr__(name: str):  # lazy: matplotlib is imported only when a report is made
    if name in __all__:
        from . import html

        return getattr(html, name)
    raise AttributeError(name)
