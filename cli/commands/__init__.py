"""One module per ``vhma`` sub-command."""
