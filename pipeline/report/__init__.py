"""Reports: the run's summary, tables, figures and galleries, the Table 1 study and the
reproduction check."""
