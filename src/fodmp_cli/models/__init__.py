"""Model code: networks, the teacher's denoiser, the one-step student, diffusion math and the numpy core.

Pure model code: no training loop, no files.
"""
