"""A checkpoint whose zip holds one member name twice is refused (zipfile reads the last one
silently, so a crafted file could hide weights behind the ones a reader inspects)."""
import warnings
import zipfile

import numpy as np
import pytest

from formation_np.training import checkpoint
from formation_np.config import preset


def test_a_duplicated_member_is_refused_naming_it(tmp_path):
    good = checkpoint.save(tmp_path / "good.npz", {"x": np.zeros(3)}, preset("smoke"))
    bad = tmp_path / "bad.npz"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info.filename))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # zipfile warns of the duplicate name
            dst.writestr("meta_json.npy", src.read("meta_json.npy"))
    checkpoint.load(good)
    with pytest.raises(ValueError, match="meta_json.npy' twice"):
        checkpoint.load(bad)
