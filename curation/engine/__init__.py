"""The run: stages, the Ray driver, worker isolation, the sink (shards + ledger), progress, fault injection."""
