import struct, subprocess, sys
b = open(sys.argv[1], 'rb').read()
assert b[:14] == b'#!AER-DAT4.0\r\n'
hsize = struct.unpack_from('<i', b, 14)[0]
pos = 18 + hsize
end = 945243
FNV_OFF, FNV_PRIME, M = 0xcbf29ce484222325, 0x100000001b3, (1 << 64) - 1
h = FNV_OFF
n = 0
samples = {}
while pos < end:
    sid, size = struct.unpack_from('<ii', b, pos)
    body = b[pos + 8: pos + 8 + size]
    pos += 8 + size
    if sid != 0:
        continue
    dec = subprocess.run(['lz4', '-d', '-c'], input=body, capture_output=True, check=True).stdout
    root = 4 + struct.unpack_from('<I', dec, 4)[0]
    vt = root - struct.unpack_from('<i', dec, root)[0]
    off = struct.unpack_from('<H', dec, vt + 4)[0]
    vec = root + off + struct.unpack_from('<I', dec, root + off)[0]
    cnt = struct.unpack_from('<I', dec, vec)[0]
    for k in range(cnt):
        t, x, y, on = struct.unpack_from('<qhhB', dec, vec + 4 + 16 * k)
        rec = struct.pack('<qhhB', t, x, y, 1 if on else 0)
        for byte in rec:
            h = ((h ^ byte) * FNV_PRIME) & M
        if n in (0, 1, 1000, 50000, 111953):
            samples[n] = (t, x, y, on)
        n += 1
print(n, hex(h), samples)
