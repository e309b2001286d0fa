"""recon subcommands, one module each."""
