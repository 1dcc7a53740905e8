"""A Huffman-only deflate block writer (RFC 1951) in numba, for the filtered rows of RGB images.

zlib-ng's Huffman-only mode (``Z_HUFFMAN_ONLY``) codes about 145 MB/s on the development machine; this
writer does the same job (one dynamic-Huffman block of literals per band, no string matching) with a
branch-free bit writer, several times faster (``bench/png.py``), and its output is ordinary deflate that
zlib, libdeflate, libpng, OpenCV and Pillow read (``tests/test_png.py``).

A block is: the 3-bit header (BFINAL, BTYPE = 2), HLIT = 0 (257 literal/length codes: the 256 literals and
end-of-block), HDIST = 0 (one distance code, of length 1, never used), HCLEN, the code-length code lengths,
the 258 code lengths (plain, no run-length codes), the literals and end-of-block. Huffman codes are at most
15 bits (7 for the code-length code), limited by halving the counts until they fit. Literals are written two
at a time from a table of the joined codes of every pair of byte values (made per block: 65,536 entries
against hundreds of thousands of bytes), so the bit writer runs once per two bytes. A block that is not
the stream's last is followed by an empty stored block (a sync flush), so the next one starts on a byte.
"""
from __future__ import annotations

import numba as nb
import numpy as np

#: the order in which code-length code lengths are written (RFC 1951, 3.2.7)
CL_ORDER = np.array([16, 17, 18, 0, 8, 7, 9, 6, 10, 5, 11, 4, 12, 3, 13, 2, 14, 1, 15], np.int64)


@nb.njit(cache=True, nogil=True)
def _huffman_lengths(freq, max_len):
    """Code lengths (<= max_len) of a Huffman code for ``freq`` (0 = unused symbol). At least two symbols get
    a code (a lone symbol is paired with another), as inflate requires for a literal/length code."""
    n = freq.shape[0]
    f = freq.astype(np.int64).copy()
    used = 0
    for i in range(n):
        if f[i] > 0:
            used += 1
    if used < 2:
        for i in range(n):
            if f[i] == 0:
                f[i] = 1
                used += 1
                if used >= 2:
                    break
    lengths = np.zeros(n, np.int64)
    while True:
        # Huffman by repeated merging of the two lightest nodes (n is small: 257 or 19)
        m = 0
        for i in range(n):
            if f[i] > 0:
                m += 1
        w = np.empty(2 * m, np.int64)
        parent = np.full(2 * m, -1, np.int64)
        alive = np.zeros(2 * m, np.bool_)
        sym = np.full(2 * m, -1, np.int64)
        k = 0
        for i in range(n):
            if f[i] > 0:
                w[k] = f[i]
                sym[k] = i
                alive[k] = True
                k += 1
        nodes = k
        for _ in range(m - 1):
            a = -1
            b = -1
            for j in range(nodes):
                if alive[j]:
                    if a < 0 or w[j] < w[a]:
                        b = a
                        a = j
                    elif b < 0 or w[j] < w[b]:
                        b = j
            alive[a] = False
            alive[b] = False
            w[nodes] = w[a] + w[b]
            alive[nodes] = True
            parent[a] = nodes
            parent[b] = nodes
            nodes += 1
        longest = 0
        for j in range(k):
            d = 0
            p = parent[j]
            while p >= 0:
                d += 1
                p = parent[p]
            lengths[sym[j]] = d
            if d > longest:
                longest = d
        if longest <= max_len:
            return lengths
        for i in range(n):              # too deep: flatten the counts and try again
            if f[i] > 0:
                f[i] = (f[i] >> 1) | 1


@nb.njit(cache=True, nogil=True)
def _canonical_codes(lengths):
    """Canonical Huffman codes of RFC 1951 (3.2.2), bit-reversed for the LSB-first bit writer."""
    max_len = 0
    for x in lengths:
        if x > max_len:
            max_len = x
    bl_count = np.zeros(max_len + 1, np.int64)
    for x in lengths:
        if x > 0:
            bl_count[x] += 1
    next_code = np.zeros(max_len + 2, np.int64)
    code = 0
    for bits in range(1, max_len + 1):
        code = (code + bl_count[bits - 1]) << 1
        next_code[bits] = code
    codes = np.zeros(lengths.shape[0], np.uint64)
    for i in range(lengths.shape[0]):
        ln = lengths[i]
        if ln > 0:
            c = next_code[ln]
            next_code[ln] += 1
            r = 0
            for _ in range(ln):
                r = (r << 1) | (c & 1)
                c >>= 1
            codes[i] = r
    return codes


@nb.njit(cache=True, nogil=True, inline="always")
def _put(out, w, acc, nbits, value, n):
    """Append the n (<= 32) low bits of value, LSB first, to the 64-bit words of ``out``: the word being
    filled is ``acc`` with ``nbits`` bits; full words are stored at ``out[w]``. Returns (w, acc, nbits)."""
    v = np.uint64(value)
    if nbits + n >= 64:
        out[w] = acc | (v << np.uint64(nbits))
        w += 1
        acc = v >> np.uint64(64 - nbits) if nbits > 0 else np.uint64(0)
        nbits = nbits + n - 64
    else:
        acc |= v << np.uint64(nbits)
        nbits += n
    return w, acc, nbits


@nb.njit(cache=True, nogil=True)
def huffman_block(data, final, cl_order, counts):
    """One deflate stream piece coding ``data`` (uint8, 1-D) as a dynamic-Huffman block of literals, byte
    aligned at its end (a sync flush unless ``final``); returns the bytes as a uint8 array. ``counts``: how
    often each byte value occurs in ``data`` (256 entries; the filter pass counts them), or an empty array
    to count here."""
    out = np.empty(huffman_words(data.shape[0]), np.uint64)
    return huffman_block_into(data, final, cl_order, counts, out, np.empty(65536, np.uint32),
                              np.empty(65536, np.uint8))


@nb.njit(cache=True, inline="always")
def huffman_words(n):
    """The 64-bit words :func:`huffman_block_into` may need for ``n`` bytes: header, 15 bits a byte, end of
    block and flush."""
    return (n * 15) // 64 + 64


@nb.njit(cache=True, nogil=True)
def huffman_block_into(data, final, cl_order, counts, out, pair_code, pair_len):
    """:func:`huffman_block` into the caller's arrays (kept ones spare a fresh allocation's page faults):
    ``out`` of at least :func:`huffman_words` words, whose first bytes are returned (a view), and scratch
    for the codes of byte pairs: ``pair_code`` (65,536 uint32) and ``pair_len`` (65,536 uint8)."""
    n = data.shape[0]
    freq = np.zeros(257, np.int64)
    if counts.shape[0] == 256:
        freq[:256] = counts
    else:
        for i in range(n):
            freq[data[i]] += 1
    freq[256] = 1                                   # end of block
    lit_len = _huffman_lengths(freq, 15)
    lit_code = _canonical_codes(lit_len)
    # code lengths to send: 257 literal/length codes, then 1 distance code of length 1
    cl_syms = np.empty(258, np.int64)
    for i in range(257):
        cl_syms[i] = lit_len[i]
    cl_syms[257] = 1
    cl_freq = np.zeros(19, np.int64)
    for s in cl_syms:
        cl_freq[s] += 1
    cl_len = _huffman_lengths(cl_freq, 7)
    cl_code = _canonical_codes(cl_len)
    hclen = 19
    while hclen > 4 and cl_len[cl_order[hclen - 1]] == 0:
        hclen -= 1
    w = 0
    acc = np.uint64(0)
    nb_ = 0
    w, acc, nb_ = _put(out, w, acc, nb_, 1 if final else 0, 1)
    w, acc, nb_ = _put(out, w, acc, nb_, 2, 2)          # dynamic Huffman
    w, acc, nb_ = _put(out, w, acc, nb_, 0, 5)          # HLIT: 257 codes
    w, acc, nb_ = _put(out, w, acc, nb_, 0, 5)          # HDIST: 1 code
    w, acc, nb_ = _put(out, w, acc, nb_, hclen - 4, 4)
    for i in range(hclen):
        w, acc, nb_ = _put(out, w, acc, nb_, cl_len[cl_order[i]], 3)
    for s in cl_syms:
        w, acc, nb_ = _put(out, w, acc, nb_, cl_code[s], cl_len[s])
    # two literals at a time: the codes of every pair of byte values joined (at most 30 bits), so the bit
    # writer runs half as often (the same bits as one code after the other)
    for b in range(256):
        for a in range(256):
            pair_code[b * 256 + a] = np.uint32(lit_code[a]) | (np.uint32(lit_code[b]) << np.uint32(lit_len[a]))
            pair_len[b * 256 + a] = lit_len[a] + lit_len[b]
    m = n - n % 2
    for i in range(0, m, 2):
        p = np.int64(data[i]) | (np.int64(data[i + 1]) << 8)
        w, acc, nb_ = _put(out, w, acc, nb_, pair_code[p], pair_len[p])
    for i in range(m, n):
        v = data[i]
        w, acc, nb_ = _put(out, w, acc, nb_, lit_code[v], lit_len[v])
    w, acc, nb_ = _put(out, w, acc, nb_, lit_code[256], lit_len[256])
    if not final:        # an empty stored block: 3 header bits, pad to a byte, LEN 0, NLEN 0xFFFF
        w, acc, nb_ = _put(out, w, acc, nb_, 0, 3)
    if nb_ % 8:
        w, acc, nb_ = _put(out, w, acc, nb_, 0, 8 - nb_ % 8)
    if not final:
        w, acc, nb_ = _put(out, w, acc, nb_, 0xFFFF0000, 32)
    # the words as little-endian bytes (LSB first, the byte order of every machine numba runs on here), and
    # the bytes of the last, partial word
    out[w] = acc
    return out[:w + 1].view(np.uint8)[:w * 8 + nb_ // 8]
