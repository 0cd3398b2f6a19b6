from PIL import Image

from mfpose.labeler.approximate_mask import approximate_mask
from mfpose.labeler.figure import PANELS, labeler_figure, panels, write_figure


def test_twelve_panels_in_the_thesis_order(tmp_path, square_scene):
    image, cam, csm, _ = square_scene()
    r = approximate_mask(image, cam, csm)
    p = panels(image, r)
    assert len(p) == 12 == len(PANELS)
    assert [t.split(" (")[0] for t, _, _ in p] == list(PANELS)
    fig = labeler_figure(image, r, "title")
    assert len(fig.axes) == 12
    out = write_figure(tmp_path / "f.png", image, r, "title")
    with Image.open(out) as im:
        assert im.size[0] > 300 and im.size[1] > 300
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically, no leftovers
