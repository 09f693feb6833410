# PNCConfig preset "auto" (torchrecon surface --config configs/surface/auto.yaml): the incident
# rays of noisy (measured) correspondences denoised over a window that follows the object's
# size in the image: the odd window nearest a tenth (denoise_frac) of the pair's equivalent
# diameter in pixels, 7 to 21 (denoise_min, denoise_max). It keeps 7 x 7 up to an object about
# 80 px across (every 96 and 128 px benchmark row, bit for bit) and gives 15 x 15 to the 256 px
# sphere (144 px): there, with 0.5 px noise, depth RMSE 0.84 % -> 0.09 % and index error
# +0.0168 -> -0.0020; the ellipsoid (11 x 11) 0.42 % -> 0.29 %, +0.0150 -> +0.0119. It widens
# beyond 7 only where the screen points' measured noise (the 7 x 7 fit's median residual) is at
# least denoise_noise_min (0.3 mm; 0.5 monitor px measure 0.55-0.62 mm, the low-noise
# end-to-end inputs 0.16-0.20 mm, which keep 7 and their 7 x 7 result). Not the default: the
# 256 px thin lens's index moves +0.015 -> +0.045. The rows: docs/surface.md, "A denoising
# window that follows the object's size" and "... and the measured noise". Exact input wants
# no denoising at all (0).
denoise_window: auto
