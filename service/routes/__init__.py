"""HTTP routes: thin handlers over the job backend."""
