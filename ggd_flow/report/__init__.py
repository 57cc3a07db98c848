"""The run report (docs/report.md): the paper's tables, pictures per sequence, an offline 3D view and
how the run was made, as HTML and Markdown. Plain functions on arrays and tables; the ``report``
stage (stages/report.py) loads the artifacts into :mod:`ggd_flow.report.data` and writes the files.

* :mod:`~ggd_flow.report.tables`: the layout of the paper's Tables I and II;
* :mod:`~ggd_flow.report.plots`: matplotlib pictures as PNG bytes;
* :mod:`~ggd_flow.report.viewer`: the three.js 3D view's data and code;
* :mod:`~ggd_flow.report.build`: the report's content as blocks (:mod:`~ggd_flow.report.document`);
* :mod:`~ggd_flow.report.html`, :mod:`~ggd_flow.report.markdown`: the two renderings.
"""
