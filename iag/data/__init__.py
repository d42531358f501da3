"""The data: reading clouds, images and boxes (``io``), PIAD's files and lists (``piad_files``), the PIAD
dataset (``piad_dataset``), its training augmentation (``augment``), batches (``collate``), corruptions
(``corrupt``, ``corrupt_pointcloud_c``, ``piad_c``) and a cloud's up axis (``orientation``).
"""
