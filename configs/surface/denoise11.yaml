# PNCConfig preset "denoise11" (torchrecon surface --config configs/surface/denoise11.yaml):
# the incident rays of noisy (measured) correspondences denoised over 11 x 11 pixels instead
# of the default 7 x 7. The fit's noise reduction grows with its pixel count, and at 256 x 256
# a 7 x 7 window covers a quarter of the object area it covers at 128 x 128. Measured on the
# noisy (0.5 px) sphere, ellipsoid (128, 256 px) and blob (128 px): better on every row but
# the 128 px sphere's index (-0.0059 against +0.0036); worse on the thin lens at 96 px (its
# index -0.105): for rounded objects at 256 px and above. The rows: docs/surface.md, "A wider
# denoising window". configs/surface/auto.yaml: a window that follows the object's size
# instead. Exact input wants no denoising at all (0).
denoise_window: 11
