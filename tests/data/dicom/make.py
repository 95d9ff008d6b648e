"""Writes the compressed and multi-frame DICOM test files under this
directory (issue #28 item 5), one directory per case, each with
`expected.raw`: the volume's stored values, slice after slice in position
order, little endian (u8 or 16-bit as the case's `meta.json` says).

The values are known independently of the decoder under test (dicom-rs's
dicom-pixeldata): for lossless syntaxes they are the generated pixels
themselves; for lossy ones the decode of another implementation
(libjpeg-turbo, OpenJPEG through imagecodecs). The encoders are
imagecodecs' (libjpeg-turbo, OpenJPEG, CharLS) and pydicom's (RLE,
deflate, big endian). Run with pydicom 3 and imagecodecs:

    python3 -m venv /tmp/v && /tmp/v/bin/pip install pydicom imagecodecs numpy
    /tmp/v/bin/python tests/data/dicom/make.py
"""

import json
import os
import shutil

import imagecodecs
import numpy as np
import pydicom
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.encaps import encapsulate
from pydicom.uid import (
    UID,
    ExplicitVRLittleEndian,
    ExplicitVRBigEndian,
    DeflatedExplicitVRLittleEndian,
    RLELossless,
    JPEGBaseline8Bit,
    JPEGLossless,
    JPEGLosslessSV1,
    JPEG2000Lossless,
    JPEG2000,
    JPEGLSLossless,
    generate_uid,
)

HERE = os.path.dirname(os.path.abspath(__file__))
ROWS, COLS = 24, 32
CT = "1.2.840.10008.5.1.4.1.1.2"
ENHANCED_CT = "1.2.840.10008.5.1.4.1.1.2.1"


def pixels(z, bits, signed=False):
    """A smooth pattern plus noise, different per slice, in `bits` bits."""
    rng = np.random.default_rng(100 + z)
    y, x = np.mgrid[0:ROWS, 0:COLS]
    top = (1 << bits) - 1
    v = (np.sin(x / 5.0 + z) + np.cos(y / 4.0)) * top / 5 + top / 2
    v = v + rng.integers(-top // 20, top // 20 + 1, size=v.shape)
    v = np.clip(v, 0, top)
    if signed:
        v = v - (1 << (bits - 1))
        return v.astype(np.int16)
    return v.astype(np.uint8 if bits <= 8 else np.uint16)


def base(sop_class, arr, z, signed=False, bits_stored=None):
    ds = Dataset()
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = generate_uid(entropy_srcs=[f"flexblock-{sop_class}-{z}-{arr.dtype}"])
    ds.Modality = "CT"
    ds.Rows, ds.Columns = arr.shape[-2], arr.shape[-1]
    ds.SamplesPerPixel = 1
    ds.PhotometricInterpretation = "MONOCHROME2"
    ds.BitsAllocated = arr.dtype.itemsize * 8
    ds.BitsStored = bits_stored or ds.BitsAllocated
    ds.HighBit = ds.BitsStored - 1
    ds.PixelRepresentation = 1 if signed else 0
    ds.ImagePositionPatient = [0, 0, float(z) * 2.5]
    ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
    ds.PixelSpacing = [0.7, 0.5]
    ds.RescaleSlope = 1
    ds.RescaleIntercept = 0
    return ds


def save(ds, path, ts, little=True):
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = ds.SOPClassUID
    meta.MediaStorageSOPInstanceUID = ds.SOPInstanceUID
    meta.TransferSyntaxUID = ts
    ds.file_meta = meta
    ds.save_as(path, enforce_file_format=True, little_endian=little, implicit_vr=False)


def case(name, meta, slices):
    d = os.path.join(HERE, name)
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)
    with open(os.path.join(d, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1, sort_keys=True)
        f.write("\n")
    return d


def expected(d, volume):
    np.ascontiguousarray(volume).astype(volume.dtype.newbyteorder("<")).tofile(
        os.path.join(d, "expected.raw")
    )


def encapsulated_series(name, ts, bits, encode, reference=None, stored=None, tolerance=0):
    """Two slices, each one frame of `encode`d pixels (written in reverse
    file-name order of their positions, so order comes from positions)."""
    vols = []
    d = case(name, {"transfer_syntax": str(ts), "bits": 8 if bits <= 8 else 16,
                    "signed": False, "dims": [COLS, ROWS, 2], "tolerance": tolerance}, 2)
    for z in range(2):
        arr = pixels(z, bits)
        code = encode(arr)
        if reference is None and not str(ts).endswith(".4.80"):
            assert (imagecodecs.imread(code) == arr).all(), name  # lossless
        ds = base(CT, arr, z, bits_stored=stored)
        ds.PixelData = encapsulate([code])
        ds["PixelData"].VR = "OB"
        ds["PixelData"].is_undefined_length = True
        save(ds, os.path.join(d, f"s{1 - z}.dcm"), ts)
        vols.append(reference(code) if reference else arr)
    expected(d, np.stack(vols))


def rle_series():
    d = case("rle", {"transfer_syntax": str(RLELossless), "bits": 16, "signed": False,
                     "dims": [COLS, ROWS, 2], "tolerance": 0}, 2)
    vols = []
    for z in range(2):
        arr = pixels(z, 12)
        ds = base(CT, arr, z, bits_stored=12)
        ds.PixelData = arr.tobytes()
        ds.compress(RLELossless, arr, encoding_plugin="pydicom")
        save(ds, os.path.join(d, f"s{1 - z}.dcm"), RLELossless)
        vols.append(arr)
    expected(d, np.stack(vols))


def native_series(name, ts, signed, little=True):
    d = case(name, {"transfer_syntax": str(ts), "bits": 16, "signed": signed,
                    "dims": [COLS, ROWS, 2], "tolerance": 0}, 2)
    vols = []
    for z in range(2):
        arr = pixels(z, 12, signed=signed)
        ds = base(CT, arr, z, signed=signed, bits_stored=12)
        order = "<" if little else ">"
        ds.PixelData = arr.astype(arr.dtype.newbyteorder(order)).tobytes()
        ds["PixelData"].VR = "OW"
        save(ds, os.path.join(d, f"s{1 - z}.dcm"), ts, little=little)
        vols.append(arr)
    expected(d, np.stack(vols))


def signed_lossless_series():
    """Signed 12-bit CT in JPEG Lossless: the codec stores each sample's
    12-bit two's-complement pattern as an unsigned 12-bit value, which the
    reader must sign-extend."""
    d = case("jpeg_lossless_signed", {"transfer_syntax": str(JPEGLosslessSV1), "bits": 16,
                                      "signed": True, "dims": [COLS, ROWS, 2], "tolerance": 0}, 2)
    vols = []
    for z in range(2):
        arr = pixels(z, 12, signed=True)
        pattern = (arr.astype(np.int32) & 0xFFF).astype(np.uint16)
        code = imagecodecs.jpeg8_encode(pattern, lossless=True, predictor=1, bitspersample=12)
        assert (imagecodecs.imread(code) == pattern).all()
        ds = base(CT, arr, z, signed=True, bits_stored=12)
        ds.PixelData = encapsulate([code])
        ds["PixelData"].VR = "OB"
        ds["PixelData"].is_undefined_length = True
        save(ds, os.path.join(d, f"s{1 - z}.dcm"), JPEGLosslessSV1)
        vols.append(arr)
    expected(d, np.stack(vols))


def enhanced(name, ts):
    """One Enhanced CT file of 3 frames, the frames' positions (from the
    per-frame functional groups) in reverse order of the frames."""
    frames = [pixels(z, 12) for z in range(3)]
    d = case(name, {"transfer_syntax": str(ts), "bits": 16, "signed": False,
                    "dims": [COLS, ROWS, 3], "tolerance": 0, "spacing": [0.5, 0.7, 1.25]}, 1)
    ds = base(ENHANCED_CT, frames[0], 0, bits_stored=12)
    for k in ("ImagePositionPatient", "ImageOrientationPatient", "PixelSpacing",
              "RescaleSlope", "RescaleIntercept"):
        delattr(ds, k)
    ds.NumberOfFrames = 3
    shared = Dataset()
    measures = Dataset()
    measures.PixelSpacing = [0.7, 0.5]
    measures.SliceThickness = 1.25
    shared.PixelMeasuresSequence = [measures]
    orient = Dataset()
    orient.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
    shared.PlaneOrientationSequence = [orient]
    transform = Dataset()
    transform.RescaleSlope = 1
    transform.RescaleIntercept = 0
    transform.RescaleType = "HU"
    shared.PixelValueTransformationSequence = [transform]
    ds.SharedFunctionalGroupsSequence = [shared]
    per = []
    for f in range(3):
        item = Dataset()
        pos = Dataset()
        # Frame f lies at z = (2 - f) * 1.25: the file holds them top down.
        pos.ImagePositionPatient = [0, 0, (2 - f) * 1.25]
        item.PlanePositionSequence = [pos]
        per.append(item)
    ds.PerFrameFunctionalGroupsSequence = per
    stack = np.stack(frames[::-1])  # frame f holds slice 2 - f
    if ts == RLELossless:
        ds.PixelData = stack.tobytes()
        ds.compress(RLELossless, stack, encoding_plugin="pydicom")
    else:
        ds.PixelData = stack.tobytes()
        ds["PixelData"].VR = "OW"
    save(ds, os.path.join(d, "volume.dcm"), ts)
    expected(d, np.stack(frames))


def main():
    rle_series()
    encapsulated_series(
        "jpeg_baseline", JPEGBaseline8Bit, 8,
        lambda a: imagecodecs.jpeg8_encode(a, level=90),
        reference=imagecodecs.jpeg8_decode, tolerance=2,
    )
    encapsulated_series(
        "jpeg_lossless", JPEGLossless, 12,
        lambda a: imagecodecs.jpeg8_encode(a, lossless=True, predictor=6, bitspersample=12),
        stored=12,
    )
    encapsulated_series(
        "jpeg_lossless_sv1", JPEGLosslessSV1, 12,
        lambda a: imagecodecs.jpeg8_encode(a, lossless=True, predictor=1, bitspersample=12),
        stored=12,
    )
    encapsulated_series(
        "j2k_lossless", JPEG2000Lossless, 12,
        lambda a: imagecodecs.jpeg2k_encode(a, level=0, codecformat="J2K", reversible=True, bitspersample=12),
        stored=12,
    )
    encapsulated_series(
        "j2k", JPEG2000, 12,
        lambda a: imagecodecs.jpeg2k_encode(a, level=45, codecformat="J2K", reversible=False, bitspersample=12),
        reference=imagecodecs.jpeg2k_decode, stored=12, tolerance=2,
    )
    encapsulated_series(
        "jpeg_ls", JPEGLSLossless, 12,
        lambda a: imagecodecs.jpegls_encode(a),
        stored=12,
    )
    signed_lossless_series()
    native_series("deflated", DeflatedExplicitVRLittleEndian, signed=False)
    native_series("big_endian", ExplicitVRBigEndian, signed=True, little=False)
    enhanced("enhanced", ExplicitVRLittleEndian)
    enhanced("enhanced_rle", RLELossless)
    # The native and RLE cases read back as written through pydicom's
    # own decoders (it has none for the JPEG family here; those codestreams
    # were checked by imagecodecs' round trip above, lossless ones exactly).
    for name in ["rle", "deflated", "big_endian", "enhanced", "enhanced_rle"]:
        d = os.path.join(HERE, name)
        m = json.load(open(os.path.join(d, "meta.json")))
        dt = {(16, False): "<u2", (16, True): "<i2"}[(m["bits"], m["signed"])]
        want = np.fromfile(os.path.join(d, "expected.raw"), dtype=dt)
        files = sorted(f for f in os.listdir(d) if f.endswith(".dcm"))
        got = np.concatenate([pydicom.dcmread(os.path.join(d, f)).pixel_array.ravel() for f in files])
        # Files (and frames) are in reverse order of position.
        got = np.concatenate([x.ravel() for x in np.split(got, m["dims"][2])[::-1]])
        assert (got == want).all(), name
    print("written:", ", ".join(sorted(n for n in os.listdir(HERE) if os.path.isdir(os.path.join(HERE, n)))))


if __name__ == "__main__":
    main()
