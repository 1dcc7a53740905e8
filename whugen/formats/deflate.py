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


@nb.njit(cache=True, nogil=True, inline="always")
def _block_header(out, w, acc, nb_, final, hlit, hdist, cl_freq, cl_order):
    """A dynamic-Huffman block's header: BFINAL, BTYPE 2, HLIT, HDIST, HCLEN and the lengths of the
    code-length code made for ``cl_freq`` (how often each of the 19 code-length symbols is sent). Returns
    (w, acc, nb_, cl_len, cl_code): that code, for the code lengths that follow."""
    cl_len = _huffman_lengths(cl_freq, 7)
    cl_code = _canonical_codes(cl_len)
    hclen = 19
    while hclen > 4 and cl_len[cl_order[hclen - 1]] == 0:
        hclen -= 1
    w, acc, nb_ = _put(out, w, acc, nb_, 1 if final else 0, 1)
    w, acc, nb_ = _put(out, w, acc, nb_, 2, 2)          # dynamic Huffman
    w, acc, nb_ = _put(out, w, acc, nb_, hlit, 5)
    w, acc, nb_ = _put(out, w, acc, nb_, hdist, 5)
    w, acc, nb_ = _put(out, w, acc, nb_, hclen - 4, 4)
    for i in range(hclen):
        w, acc, nb_ = _put(out, w, acc, nb_, cl_len[cl_order[i]], 3)
    return w, acc, nb_, cl_len, cl_code


@nb.njit(cache=True, nogil=True, inline="always")
def _block_end(out, w, acc, nb_, eob_code, eob_len, final):
    """The end-of-block code, then the stream made byte-aligned: unless ``final``, by a sync flush (an empty
    stored block: 3 header bits, pad to a byte, LEN 0, NLEN 0xFFFF), else by padding. Returns (w, acc, nb_)."""
    w, acc, nb_ = _put(out, w, acc, nb_, eob_code, eob_len)
    if not final:
        w, acc, nb_ = _put(out, w, acc, nb_, 0, 3)
    if nb_ % 8:
        w, acc, nb_ = _put(out, w, acc, nb_, 0, 8 - nb_ % 8)
    if not final:
        w, acc, nb_ = _put(out, w, acc, nb_, 0xFFFF0000, 32)
    return w, acc, nb_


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
    # HLIT 0: 257 codes; HDIST 0: 1 code
    w, acc, nb_, cl_len, cl_code = _block_header(out, 0, np.uint64(0), 0, final, 0, 0, cl_freq, cl_order)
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
    w, acc, nb_ = _block_end(out, w, acc, nb_, lit_code[256], lit_len[256], final)
    # the words as little-endian bytes (LSB first, the byte order of every machine numba runs on here), and
    # the bytes of the last, partial word
    out[w] = acc
    return out[:w + 1].view(np.uint8)[:w * 8 + nb_ // 8]


# ---------------------------------------------------------------------------------------------------------
# Run blocks: a byte stream that holds one fill value everywhere but at listed positions ("events"), coded as
# literals and distance-1 matches (what zlib's run-length strategy finds, found here from the events without
# reading the stream byte by byte). The EXR writer lists the events of a normal map's predicted bytes from
# where the pixels change (:func:`whugen.formats.exr._run_events`).

#: deflate's length codes (RFC 1951, 3.2.5): the first length of codes 257-285 and their extra bits
_LEN_BASE = np.array([3, 4, 5, 6, 7, 8, 9, 10, 11, 13, 15, 17, 19, 23, 27, 31, 35, 43, 51, 59, 67, 83, 99, 115,
                      131, 163, 195, 227, 258], np.int64)
_LEN_EXTRA = np.array([0] * 8 + [1] * 4 + [2] * 4 + [3] * 4 + [4] * 4 + [5] * 4 + [0], np.int64)


def _length_table() -> np.ndarray:
    """(259, 3) int64: for a match length 3-258, its code (257-285), its extra bits' count and value."""
    t = np.zeros((259, 3), np.int64)
    for ln in range(3, 259):
        i = 28 if ln == 258 else int(np.searchsorted(_LEN_BASE[:28], ln, side="right")) - 1
        t[ln] = (257 + i, _LEN_EXTRA[i], ln - _LEN_BASE[i])
    return t


LENGTH_TABLE = _length_table()
#: a run token PAIR + v: the literal v, then a literal of the stream's fill value
PAIR = 515
_ADLER_MOD = 65521
#: Adler-32's sums are reduced only once they pass these (a division is slow): below them, a run of fewer
#: than 2^24 bytes adds less than 2^24 * 2^32 + 255 * 2^47 to the second, far from int64's end
_ADLER_LAZY = 1 << 47
_ADLER_LAZY_A = 1 << 32


@nb.njit(cache=True, nogil=True, inline="always")
def run_fill(tok, nt, freq, run, prev, fill):
    """Tokens for ``run`` (> 0) fill bytes after a byte ``prev`` (-1: none; else the last token written is
    its literal): a literal first unless ``prev`` is the fill (a distance-1 match copies the byte before
    it), joined with that last literal into one token, then matches of up to 258, then the rest (fewer
    than 3) as literals. Returns the tokens' new count."""
    if prev != fill:
        if prev >= 0:               # the literal just written and this one as one token (PAIR + prev)
            tok[nt - 1] = PAIR + prev
        else:
            tok[nt] = fill
            nt += 1
        freq[fill] += 1
        run -= 1
    while run >= 3:
        ln = run if run < 258 else 258
        tok[nt] = 256 + ln
        nt += 1
        freq[LENGTH_TABLE[ln, 0]] += 1
        run -= ln
    for _ in range(run):
        tok[nt] = fill
        nt += 1
        freq[fill] += 1
    return nt


@nb.njit(cache=True, nogil=True, inline="always")
def adler_run(a, b, run, v):
    """Adler-32's two sums (unreduced, see :data:`_ADLER_LAZY`) after ``run`` bytes of value ``v``."""
    b += run * a + v * ((run * (run + 1)) // 2)
    a += run * v
    if b >= _ADLER_LAZY or a >= _ADLER_LAZY_A:
        a %= _ADLER_MOD
        b %= _ADLER_MOD
    return a, b


@nb.njit(cache=True, nogil=True, inline="always")
def run_event(tok, nt, freq, pos, prev, a, b, p, v, fill):
    """Tokens up to the event at ``p`` (> = ``pos``, the first byte no token covers yet) of byte ``v``: the
    fill bytes before it (:func:`run_fill`), then ``v`` as a literal; the Adler-32 sums ``a``, ``b`` taken
    along. Returns (nt, pos, prev, a, b) after it."""
    if p > pos:
        a, b = adler_run(a, b, p - pos, fill)
        nt = run_fill(tok, nt, freq, p - pos, prev, fill)
    a, b = adler_run(a, b, 1, v)
    tok[nt] = v
    freq[v] += 1
    return nt + 1, p + 1, v, a, b


@nb.njit(cache=True, nogil=True, inline="always")
def run_end(tok, nt, freq, pos, prev, a, b, total, fill):
    """The tokens of the fill bytes from ``pos`` to the stream's end, and end-of-block counted; returns
    (tokens, Adler-32)."""
    if total > pos:
        a, b = adler_run(a, b, total - pos, fill)
        nt = run_fill(tok, nt, freq, total - pos, prev, fill)
    freq[256] += 1
    return nt, ((b % _ADLER_MOD) << 16) | (a % _ADLER_MOD)


@nb.njit(cache=True, nogil=True)
def run_tokens(ev_pos, ev_val, n_ev, total, fill, tok, freq):
    """The tokens of a ``total``-byte stream (fewer than 2^24) that is ``fill`` but at the ``n_ev`` events
    (positions increasing, each with its byte): ``tok`` (``total`` entries) gets a literal as its byte value
    (0-255) and a distance-1 match of length L (3-258) as 256 + L; ``freq`` (286, zeroed here) the
    literal/length symbols' counts, the end-of-block's included. Returns (tokens, the stream's Adler-32),
    the checksum taken run by run. (The EXR and PNG writers find their events and make the tokens in one
    pass, with the same helpers.)"""
    freq[:] = 0
    nt, pos, prev, a, b = 0, 0, -1, np.int64(1), np.int64(0)
    for e in range(n_ev):
        nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, ev_pos[e], np.int64(ev_val[e]), fill)
    return run_end(tok, nt, freq, pos, prev, a, b, total, fill)


@nb.njit(cache=True, inline="always")
def run_block_bytes(total):
    """The bytes :func:`zlib_run_stream_into` may need for a ``total``-byte stream: the zlib header, a block
    header, at most 21 bits a token (a token covers a byte or more), the checksum."""
    return ((total * 21) // 64 + 160) * 8


@nb.njit(cache=True, nogil=True)
def zlib_run_stream_into(tok, nt, freq, fill, adler, cl_order, out):
    """A whole zlib stream (RFC 1950: header, one final block of :func:`run_tokens`' tokens, the Adler-32)
    into ``out`` (:func:`run_block_into`); returns its length."""
    return run_block_into(tok, nt, freq, fill, adler, True, True, cl_order, out)


@nb.njit(cache=True, nogil=True)
def run_block_into(tok, nt, freq, fill, adler, final, zlib_wrap, cl_order, out):
    """One dynamic-Huffman deflate block of :func:`run_tokens`' tokens into ``out`` (uint8, at least
    :func:`run_block_bytes` bytes, its length a multiple of 8), byte-aligned at its end: a sync flush (an
    empty stored block) unless ``final``; with ``zlib_wrap`` (and ``final``) a whole zlib stream, its header
    before and ``adler`` after. Returns the bytes' count. Distances are all 1: the distance code has two
    codes of one bit (a complete code, as every inflate accepts), only the first used."""
    words = out.view(np.uint64)
    lit_len = _huffman_lengths(freq, 15)
    lit_code = _canonical_codes(lit_len)
    nlit = 286
    while nlit > 257 and lit_len[nlit - 1] == 0:
        nlit -= 1
    # the code lengths to send (nlit literal/length, then 2 distance) with runs of zeros as codes 17 / 18
    seq = np.empty(nlit + 2, np.int64)
    for i in range(nlit):
        seq[i] = lit_len[i]
    seq[nlit] = 1
    seq[nlit + 1] = 1
    cl_sym = np.empty(nlit + 2, np.int64)
    cl_ext = np.empty(nlit + 2, np.int64)
    ns = 0
    i = 0
    while i < nlit + 2:
        if seq[i] == 0:
            j = i
            while j < nlit + 2 and seq[j] == 0 and j - i < 138:
                j += 1
            z = j - i
            if z >= 11:
                cl_sym[ns] = 18
                cl_ext[ns] = z - 11
                ns += 1
                i = j
                continue
            if z >= 3:
                cl_sym[ns] = 17
                cl_ext[ns] = z - 3
                ns += 1
                i = j
                continue
        cl_sym[ns] = seq[i]
        cl_ext[ns] = 0
        ns += 1
        i += 1
    cl_freq = np.zeros(19, np.int64)
    for k in range(ns):
        cl_freq[cl_sym[k]] += 1
    w = 0
    acc = np.uint64(0)
    nb_ = 0
    if zlib_wrap:
        w, acc, nb_ = _put(words, w, acc, nb_, 0x0178, 16)   # zlib header 78 01: deflate, 32 KB window
    # HDIST 1: 2 distance codes
    w, acc, nb_, cl_len, cl_code = _block_header(words, w, acc, nb_, final, nlit - 257, 1, cl_freq, cl_order)
    for k in range(ns):
        s = cl_sym[k]
        w, acc, nb_ = _put(words, w, acc, nb_, cl_code[s], cl_len[s])
        if s == 17:
            w, acc, nb_ = _put(words, w, acc, nb_, cl_ext[k], 3)
        elif s == 18:
            w, acc, nb_ = _put(words, w, acc, nb_, cl_ext[k], 7)
    # every token's bits from one table: a literal's code, a literal's and the fill's joined, or a match's
    # length code, its extra bits and distance code 0 (the bit 0) joined
    tab_code = np.zeros(PAIR + 256, np.uint64)
    tab_len = np.zeros(PAIR + 256, np.int64)
    for t in range(256):
        tab_code[t] = lit_code[t]
        tab_len[t] = lit_len[t]
        if lit_len[t] > 0:
            tab_code[PAIR + t] = lit_code[t] | (lit_code[fill] << np.uint64(lit_len[t]))
            tab_len[PAIR + t] = lit_len[t] + lit_len[fill]
    for ln in range(3, 259):
        c = LENGTH_TABLE[ln, 0]
        if lit_len[c] > 0:
            tab_code[256 + ln] = lit_code[c] | np.uint64(LENGTH_TABLE[ln, 2] << lit_len[c])
            tab_len[256 + ln] = lit_len[c] + LENGTH_TABLE[ln, 1] + 1
    for k in range(nt):
        t = tok[k]
        w, acc, nb_ = _put(words, w, acc, nb_, tab_code[t], tab_len[t])
    w, acc, nb_ = _block_end(words, w, acc, nb_, lit_code[256], lit_len[256], final)
    words[w] = acc
    n = w * 8 + nb_ // 8
    if zlib_wrap:
        for k in range(4):                                # Adler-32, big-endian
            out[n + k] = (adler >> (24 - 8 * k)) & 255
        n += 4
    return n
