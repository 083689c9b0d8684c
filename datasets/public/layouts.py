"""The published folder layouts of N-CARS, N-MNIST and N-Caltech101."""

from __future__ import annotations

from .tree import ClassFolderTree


class NCars(ClassFolderTree):
    """N-CARS (Sironi et al. 2018): ``root/{train,test}/{background,cars}/*.dat``, 120x100 ATIS crops.

    Labels: ``"background"`` (0) and ``"cars"`` (1).
    """

    CLASSES = ("background", "cars")
    SENSOR = (120, 100)

    def __init__(self, root, split: str = "train"):
        super().__init__(root, (".dat",), split=split, classes=self.CLASSES, sensor_size=self.SENSOR)


class NMnist(ClassFolderTree):
    """N-MNIST (Orchard et al. 2015): ``root/{Train,Test}/{0..9}/*.bin``, 34x34 ATIS saccades.

    Labels are the digit folder names ``"0"`` … ``"9"``, which sort in digit order.
    """

    SENSOR = (34, 34)

    def __init__(self, root, split: str = "Train"):
        super().__init__(root, (".bin",), split=split, sensor_size=self.SENSOR)


class NCaltech101(ClassFolderTree):
    """N-Caltech101 (Orchard et al. 2015): ``root/<category>/*.bin``, one folder per category, no split.

    Labels are the category folder names, sorted (``BACKGROUND_Google`` included when present).
    """

    SENSOR = (240, 180)

    def __init__(self, root):
        super().__init__(root, (".bin",), sensor_size=self.SENSOR)
