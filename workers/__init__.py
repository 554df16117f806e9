"""Everything that runs inside a job: mesh I/O, geometry kernels, saliency methods, pipeline."""
