"""The top floor: reports, plots and the command line. It may import everything."""
