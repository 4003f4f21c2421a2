"""What a run leaves behind: labelled results on disk and their summaries and health
(:mod:`~gexplore.records.results`), the run folder's files (:mod:`~gexplore.records.outputs`),
which run a folder holds (:mod:`~gexplore.records.folder`) and figures
(:mod:`~gexplore.records.plots`). Import the modules themselves."""

__all__ = ["folder", "outputs", "plots", "results"]
