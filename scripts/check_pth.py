#!/usr/bin/env python3
"""Checks that a .pth file is a checkpoint torch.load (PyTorch 1.13+) can read, without torch.

Opens the zip as torch does, unpickles <archive>/data.pkl with stand-ins for the torch classes
and checks every storage reference: the member exists, is stored (uncompressed), starts on a
64-byte boundary, holds numel * itemsize bytes, and every tensor view fits in its storage.
Exit status 0 when the file passes, 1 with a message otherwise.

  check_pth.py FILE [--strict] [--expect-keys k1,k2,...]

--strict: only the globals premamba's writer emits are allowed (no opaque Python objects).
"""
import collections
import pickle
import struct
import sys
import zipfile

ITEMSIZE = {
    "FloatStorage": 4, "DoubleStorage": 8, "HalfStorage": 2, "BFloat16Storage": 2,
    "LongStorage": 8, "IntStorage": 4, "ShortStorage": 2, "CharStorage": 1,
    "ByteStorage": 1, "BoolStorage": 1,
}


class Fail(Exception):
    pass


class StorageType:
    def __init__(self, name):
        self.name = name


class Storage:
    def __init__(self, key, itemsize, numel):
        self.key, self.itemsize, self.numel = key, itemsize, numel


class Tensor:
    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, tuple(size), tuple(stride)

    def __repr__(self):
        return "Tensor%s" % (self.size,)


def rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks, metadata=None):
    if not isinstance(storage, Storage):
        raise Fail("_rebuild_tensor_v2 of a %r, not a storage" % (storage,))
    if len(size) != len(stride):
        raise Fail("size %r and stride %r differ in rank" % (size, stride))
    if not isinstance(hooks, collections.OrderedDict):
        raise Fail("backward hooks are a %r, not an OrderedDict" % type(hooks))
    if all(s > 0 for s in size):
        last = offset + sum((s - 1) * st for s, st in zip(size, stride))
        if offset < 0 or last >= storage.numel:
            raise Fail("tensor view %r/%r at %d outside storage %s of %d elements"
                       % (size, stride, offset, storage.key, storage.numel))
    return Tensor(storage, offset, size, stride)


def rebuild_parameter(data, requires_grad, hooks):
    return data


class Opaque:
    """Any other Python object (numpy scalar, optimizer class): accepted, not interpreted."""

    def __init__(self, *args, **kwargs):
        self.args = args

    def __call__(self, *args, **kwargs):
        return Opaque(*args)

    def __setstate__(self, state):
        self.state = state


class Unpickler(pickle.Unpickler):
    def __init__(self, data, zf, prefix, strict):
        super().__init__(data)
        self.zf, self.prefix, self.strict = zf, prefix, strict
        self.infos = {i.filename: i for i in zf.infolist()}
        self.raw = zf.fp
        self.seen = {}

    def find_class(self, module, name):
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return rebuild_tensor_v2
        if module == "torch" and name in ITEMSIZE:
            return StorageType(name)
        if (module, name) == ("collections", "OrderedDict"):
            return collections.OrderedDict
        if (module, name) == ("_codecs", "encode"):
            return super().find_class(module, name)
        if self.strict:
            raise Fail("global %s.%s is not one premamba writes" % (module, name))
        if module == "torch._utils" and name == "_rebuild_parameter":
            return rebuild_parameter
        if (module, name) in (("collections", "defaultdict"), ("__builtin__", "dict"),
                              ("builtins", "dict"), ("__builtin__", "set"), ("builtins", "set")):
            return super().find_class(module, name)
        if (module, name) in (("__builtin__", "getattr"), ("builtins", "getattr")):
            return lambda obj, attr: Opaque(obj, attr)
        return type(name, (Opaque,), {})

    def persistent_load(self, pid):
        if not isinstance(pid, tuple) or len(pid) != 5 or pid[0] != "storage":
            raise Fail("persistent id %r is not ('storage', type, key, location, numel)" % (pid,))
        _, stype, key, location, numel = pid
        if not isinstance(stype, StorageType):
            raise Fail("storage %r has type %r, not a torch storage class" % (key, stype))
        if not isinstance(location, str) or not (location == "cpu" or location.startswith("cuda")):
            raise Fail("storage %r has location %r" % (key, location))
        if key in self.seen:
            return self.seen[key]
        member = self.prefix + "data/" + str(key)
        info = self.infos.get(member)
        if info is None:
            raise Fail("storage %r: member %s missing from the archive" % (key, member))
        want = numel * ITEMSIZE[stype.name]
        if info.file_size != want:
            raise Fail("storage %r: %d bytes, expected %d x %d" % (key, info.file_size, numel,
                                                                     ITEMSIZE[stype.name]))
        if info.compress_type != zipfile.ZIP_STORED:
            raise Fail("storage %r is compressed (torch.load needs stored members)" % key)
        self.raw.seek(info.header_offset)
        head = self.raw.read(30)
        name_len, extra_len = struct.unpack("<HH", head[26:30])
        start = info.header_offset + 30 + name_len + extra_len
        if start % 64:
            raise Fail("storage %r data at byte %d is not 64-byte aligned" % (key, start))
        if self.zf.read(member) is None:
            raise Fail("storage %r unreadable" % key)
        s = Storage(key, ITEMSIZE[stype.name], numel)
        self.seen[key] = s
        return s


def check(path, strict=False, expect_keys=()):
    zf = zipfile.ZipFile(path)
    names = zf.namelist()
    pkls = [n for n in names if n == "data.pkl" or n.endswith("/data.pkl")]
    if len(pkls) != 1:
        raise Fail("expected one data.pkl, found %r" % pkls)
    prefix = pkls[0][:-len("data.pkl")]
    if zf.testzip() is not None:
        raise Fail("CRC error in %s" % zf.testzip())
    version = zf.read(prefix + "version") if prefix + "version" in names else None
    if version is None or version.strip() not in (b"1", b"2", b"3"):
        raise Fail("version record %r" % (version,))
    import io
    obj = Unpickler(io.BytesIO(zf.read(pkls[0])), zf, prefix, strict).load()
    for k in expect_keys:
        if not isinstance(obj, dict) or k not in obj:
            raise Fail("top-level key %r missing (keys: %r)" % (k, list(obj)[:20]))
    sd = obj.get("state_dict", obj) if isinstance(obj, dict) else None
    if not isinstance(sd, collections.OrderedDict):
        raise Fail("state_dict is a %r, not an OrderedDict" % type(sd))
    n = sum(1 for v in sd.values() if isinstance(v, Tensor))
    if n != len(sd):
        raise Fail("state_dict has non-tensor values")
    return "%s: ok, archive %r, %d state_dict tensors, %d storages" % (
        path, prefix.rstrip("/"), n, sum(1 for x in names if "/data/" in x))


def main(argv):
    args = [a for a in argv[1:] if not a.startswith("--")]
    strict = "--strict" in argv
    keys = ()
    for a in argv[1:]:
        if a.startswith("--expect-keys="):
            keys = tuple(k for k in a.split("=", 1)[1].split(",") if k)
    if len(args) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    try:
        print(check(args[0], strict, keys))
    except (Fail, pickle.UnpicklingError, zipfile.BadZipFile, KeyError, ValueError, EOFError) as e:
        print("%s: FAIL: %s" % (args[0], e), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
