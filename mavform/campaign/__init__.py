"""Monte-Carlo campaigns: many runs of one scenario over axes of values, on Dask.

- :mod:`~mavform.campaign.spec`: the records, the ``run.<name>`` option table
  (:data:`~mavform.campaign.spec.RUN_KEYS`) and the pass criteria
  (:data:`~mavform.campaign.spec.CRITERIA`);
- :mod:`~mavform.campaign.loader`: the strict campaign-file loader;
- :mod:`~mavform.campaign.paths`: paths into a scenario's TOML, TOML text back out;
- :mod:`~mavform.campaign.grid`: the runs (grid x Monte-Carlo samples), their keys;
- :mod:`~mavform.campaign.engine`: Dask client, one task per run, resume;
- :mod:`~mavform.campaign.table`: runs.csv;
- :mod:`~mavform.campaign.summary`: summary.json;
- :mod:`~mavform.campaign.figures`: the heat map and distributions.

docs/campaigns.md describes the file and the outputs.
"""
