"""experiments/slim_wheels.py on wheels written by hand."""

import os
import sys
import zipfile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import slim_wheels  # noqa: E402


def _packed_wheel(path, dist, keep, gone, byte):
  """A wheel at ``path`` holding ``keep + gone`` (100 bytes of ``byte`` each) and a RECORD
  listing them; returns the RECORD's name."""
  record = f"{dist}.dist-info/RECORD"
  with zipfile.ZipFile(path, "w") as z:
    for name in keep + gone:
      z.writestr(name, byte * 100)
    z.writestr(record, "\n".join(f"{n},sha256=0,100" for n in keep + gone) + f"\n{record},,\n")
  return record


def _kept(path, keep, record):
  """Asserts the wheel at ``path`` holds exactly ``keep`` and its RECORD, which lists them."""
  with zipfile.ZipFile(path) as z:
    assert sorted(z.namelist()) == sorted(keep + [record])
    assert [l.split(",")[0] for l in z.read(record).decode().split()] == keep + [record]


def test_drops_viewer_packages_mujocos_viewers_mjxs_test_models_and_tfps_numpy_with_their_record_lines(tmp_path):
  keep = ["mujoco/__init__.py", "mujoco/libmujoco.so.3", "mujoco/include/mujoco/experimental/a.h"]
  gone = ["mujoco/experimental/studio/ux.so", "mujoco/_simulate.cpython-312.so",
          "mujoco/_render_filament.cpython-312.so"]
  whl = tmp_path / "mujoco-3.0-cp312-cp312-linux_x86_64.whl"
  record = _packed_wheel(whl, "mujoco-3.0", keep, gone, b"x")
  # MJX's wheel loses its test models only; mujoco's rule does not apply to it, nor its to
  # mujoco's (their names differ by "-" and "_").
  mjx_keep = ["mujoco/mjx/__init__.py", "mujoco/mjx/_src/io.py", "mujoco/mjx/_simulate.py",
              "mujoco/mjx/third_party/mujoco_warp/test_data/a.xml"]
  mjx_gone = ["mujoco/mjx/test_data/humanoid/humanoid.xml", "mujoco/mjx/test_data/a.stl"]
  mjx = tmp_path / "mujoco_mjx-3.0-py3-none-any.whl"
  mjx_record = _packed_wheel(mjx, "mujoco_mjx-3.0", mjx_keep, mjx_gone, b"y")
  # TFP's wheel loses its NumPy substrate; the JAX one, which distrax imports, stays.
  tfp_keep = ["tensorflow_probability/__init__.py",
              "tensorflow_probability/substrates/jax/__init__.py",
              "tensorflow_probability/python/internal/numpy.py"]
  tfp_gone = ["tensorflow_probability/substrates/numpy/__init__.py",
              "tensorflow_probability/substrates/numpy/distributions/normal.py"]
  tfp = tmp_path / "tfp_nightly-0.26.0-py2.py3-none-any.whl"
  tfp_record = _packed_wheel(tfp, "tfp_nightly-0.26.0", tfp_keep, tfp_gone, b"z")
  (tmp_path / "glfw-2.11.1-py3-none-any.whl").write_bytes(b"")
  (tmp_path / "brax-0.14.2-py3-none-any.whl").write_bytes(b"")
  assert slim_wheels.main([str(tmp_path)]) == 0
  assert sorted(p.name for p in tmp_path.iterdir()) == [
      "brax-0.14.2-py3-none-any.whl", whl.name, mjx.name, tfp.name]
  _kept(whl, keep, record)
  _kept(mjx, mjx_keep, mjx_record)
  _kept(tfp, tfp_keep, tfp_record)
  with zipfile.ZipFile(mjx) as z:
    assert z.read("mujoco/mjx/_src/io.py") == b"y" * 100


def _wheel(path, dist, requires):
  with zipfile.ZipFile(path, "w") as z:
    z.writestr(f"{dist}.dist-info/METADATA", "Metadata-Version: 2.1\nName: x\n"
               + "".join(f"Requires-Dist: {r}\n" for r in requires))


def test_lists_the_requirements_no_carried_wheel_provides(tmp_path, capsys):
  _wheel(tmp_path / "tfp_nightly-0.26.0-py2.py3-none-any.whl", "tfp_nightly-0.26.0",
         ["decorator", "numpy>=1.13.3", "six; python_version < '3'", "gast; extra == 'tf'",
          "Dm_Tree>=0.1"])
  _wheel(tmp_path / "numpy-2.0-cp312-cp312-linux_x86_64.whl", "numpy-2.0", [])
  _wheel(tmp_path / "dm_tree-0.1.10-cp312-cp312-linux_x86_64.whl", "dm_tree-0.1.10",
         ["wrapt>=1.11; python_version >= '3.10'", "glfw"])
  # Markers are read for CPython 3.12 (six is for Python 2 only), extras are left out (gast),
  # and names compare as pip normalises them (Dm_Tree is the dm_tree wheel).
  assert slim_wheels.unmet_requirements(str(tmp_path)) == {
      "decorator": ["tfp-nightly"], "glfw": ["dm-tree"], "wrapt": ["dm-tree"]}
  assert slim_wheels.main([str(tmp_path)]) == 0
  out = capsys.readouterr().out
  # The viewers' packages, dropped on purpose, are not reported as missing.
  assert "decorator (tfp-nightly), wrapt (dm-tree)" in out and "glfw" not in out
