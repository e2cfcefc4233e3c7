"""Campaigns: sweep files, their cases run on Dask, the campaign table and figures."""
