"""BLAKE3 (the hash grtp's task manifests record) in numpy, vectorised over 1 KiB
chunks: hashes a task file at tens of MB/s without a dependency beyond numpy."""

import numpy as np

_IV = np.array(
    [0x6A09E667, 0xBB67AE85, 0x3C6EF372, 0xA54FF53A, 0x510E527F, 0x9B05688C, 0x1F83D9AB, 0x5BE0CD19],
    dtype=np.uint32,
)
_PERMUTATION = [2, 6, 3, 10, 7, 0, 4, 13, 1, 11, 12, 5, 9, 14, 15, 8]
_CHUNK_START, _CHUNK_END, _PARENT, _ROOT = 1, 2, 4, 8
_CHUNK = 1024
_BLOCK = 64


def _rotr(x, n):
    return (x >> np.uint32(n)) | (x << np.uint32(32 - n))


def _compress(cv, m, counter, block_len, flags):
    """BLAKE3's compression of N blocks at once: `cv` [N, 8], `m` [N, 16] message
    words, `counter` [N] (uint64), `block_len` and `flags` [N]; returns the first
    eight output words [N, 8] (the chaining value)."""
    n = cv.shape[0]
    s = [cv[:, i].copy() for i in range(8)]
    s += [np.full(n, _IV[i], dtype=np.uint32) for i in range(4)]
    s += [
        (counter & 0xFFFFFFFF).astype(np.uint32),
        (counter >> np.uint64(32)).astype(np.uint32),
        np.asarray(block_len, dtype=np.uint32) * np.ones(n, dtype=np.uint32),
        np.asarray(flags, dtype=np.uint32) * np.ones(n, dtype=np.uint32),
    ]
    w = [m[:, i] for i in range(16)]

    def g(a, b, c, d, x, y):
        s[a] = s[a] + s[b] + x
        s[d] = _rotr(s[d] ^ s[a], 16)
        s[c] = s[c] + s[d]
        s[b] = _rotr(s[b] ^ s[c], 12)
        s[a] = s[a] + s[b] + y
        s[d] = _rotr(s[d] ^ s[a], 8)
        s[c] = s[c] + s[d]
        s[b] = _rotr(s[b] ^ s[c], 7)

    for r in range(7):
        g(0, 4, 8, 12, w[0], w[1])
        g(1, 5, 9, 13, w[2], w[3])
        g(2, 6, 10, 14, w[4], w[5])
        g(3, 7, 11, 15, w[6], w[7])
        g(0, 5, 10, 15, w[8], w[9])
        g(1, 6, 11, 12, w[10], w[11])
        g(2, 7, 8, 13, w[12], w[13])
        g(3, 4, 9, 14, w[14], w[15])
        if r < 6:
            w = [w[i] for i in _PERMUTATION]
    return np.stack([s[i] ^ s[i + 8] for i in range(8)], axis=1)


def _chunks(words, first_counter, last_len, root):
    """Chaining values of chunks given as [N, blocks, 16] words, the last block of
    each `last_len` bytes long; `root` marks a lone chunk as the root."""
    n, blocks = words.shape[0], words.shape[1]
    cv = np.broadcast_to(_IV, (n, 8)).copy()
    counter = np.arange(first_counter, first_counter + n, dtype=np.uint64)
    for b in range(blocks):
        flags = (_CHUNK_START if b == 0 else 0) | (_CHUNK_END if b == blocks - 1 else 0)
        if root and b == blocks - 1:
            flags |= _ROOT
        length = last_len if b == blocks - 1 else _BLOCK
        cv = _compress(cv, words[:, b, :], counter, length, flags)
    return cv


def _parents(left, right, root=False):
    m = np.concatenate([left, right], axis=1)
    n = m.shape[0]
    key = np.broadcast_to(_IV, (n, 8))
    return _compress(key, m, np.zeros(n, dtype=np.uint64), _BLOCK, _PARENT | (_ROOT if root else 0))


def blake3_hex(data) -> str:
    """The BLAKE3 hash of `data` (bytes-like) as lower-case hex, as `b3sum` prints."""
    data = memoryview(data).cast("B")
    total = len(data)
    n_chunks = max(1, -(-total // _CHUNK))
    full = n_chunks - 1
    cvs = []
    if full:
        words = np.frombuffer(data[: full * _CHUNK], dtype="<u4").reshape(full, 16, 16)
        cvs.append(_chunks(words, 0, _BLOCK, False))
    tail = bytes(data[full * _CHUNK :])
    blocks = max(1, -(-len(tail) // _BLOCK))
    padded = tail + b"\0" * (blocks * _BLOCK - len(tail))
    words = np.frombuffer(padded, dtype="<u4").reshape(1, blocks, 16)
    last_len = len(tail) - (blocks - 1) * _BLOCK
    cvs.append(_chunks(words, full, last_len, n_chunks == 1))
    cvs = np.concatenate(cvs)
    if n_chunks == 1:
        return cvs[0].astype("<u4").tobytes().hex()
    # The tree is left-full: complete subtrees of the sizes of n's binary digits,
    # largest first, joined right to left.
    sizes = [1 << k for k in range(n_chunks.bit_length() - 1, -1, -1) if n_chunks >> k & 1]
    roots, start = [], 0
    for size in sizes:
        level = cvs[start : start + size]
        start += size
        while level.shape[0] > 2 or (level.shape[0] == 2 and len(sizes) > 1):
            level = _parents(level[0::2], level[1::2])
        roots.append(level)
    if len(sizes) == 1:
        out = _parents(roots[0][0:1], roots[0][1:2], root=True)
    else:
        out = roots[-1]
        for i in range(len(roots) - 2, -1, -1):
            out = _parents(roots[i], out, root=i == 0)
    return out[0].astype("<u4").tobytes().hex()
