# PNCConfig preset "denoise11" (torchrecon surface --config configs/surface/denoise11.yaml):
# the incident rays of noisy (measured) correspondences denoised over 11 x 11 pixels whatever
# the object's size (the default, "auto", keeps 7 x 7 up to an object about 80 px across and
# takes a tenth of its width above: docs/surface.md, "A denoising window that follows the
# object's size"). Measured against the earlier fixed 7 x 7 default on the noisy (0.5 px)
# sphere, ellipsoid (128, 256 px) and blob (128 px): better on every row but the 128 px
# sphere's index (-0.0059 against +0.0036); worse on the thin lens at 96 px (its index
# -0.105). The rows: docs/surface.md, "A wider denoising window". Exact input wants no
# denoising at all (0).
denoise_window: 11
