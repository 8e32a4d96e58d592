"""Reports: tables, figures, the Table 1 study and the reproduction check."""
