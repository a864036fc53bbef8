"""`std::sort` as GCC's libstdc++ runs it, so that exact ties land where the C++ reference puts them.

EdgeRunner's `meto` tokenizer orders faces with `std::sort`, which is not stable: faces whose keys are
equal come out in an order that only the algorithm decides. `stl_sort(items, keys)` sorts `items`
(int64 indices into `keys`) with the same sequence of comparisons and moves as libstdc++ (GCC 12),
a re-implementation from the algorithm's published description:

- introsort: while a range holds more than 16 (`_S_threshold`) items, move the median of (second,
  middle, last) items to the front as the pivot, partition the rest around it without bounds checks
  (Hoare-style, both scans stop on equal keys), recurse on the right part, loop on the left;
- a range that exceeds the depth limit 2 * floor(log2(n)) is heap-sorted (make_heap, then pop_heap
  to the back);
- a final insertion sort: plain on the first 16 items, unguarded on the rest.

The comparison is `keys[a] < keys[b]`; equal keys are the ties whose order this reproduces.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["stl_sort"]

_THRESHOLD = 16  # libstdc++ _S_threshold


@njit(cache=True)
def _unguarded_linear_insert(a, keys, i):
    """Shift a[i] left past every larger item (an item no larger than it lies to the left)."""
    val = a[i]
    j = i - 1
    while j >= 0 and keys[val] < keys[a[j]]:
        a[j + 1] = a[j]
        j -= 1
    a[j + 1] = val


@njit(cache=True)
def _insertion_sort(a, keys, lo, hi):
    for i in range(lo + 1, hi):
        val = a[i]
        if keys[val] < keys[a[lo]]:  # smaller than the first: shift the whole prefix right
            for k in range(i, lo, -1):
                a[k] = a[k - 1]
            a[lo] = val
        else:
            _unguarded_linear_insert(a, keys, i)


@njit(cache=True)
def _move_median_to_first(a, keys, result, x, y, z):
    """Swap the median of a[x], a[y], a[z] into a[result] (libstdc++'s branch order)."""
    kx, ky, kz = keys[a[x]], keys[a[y]], keys[a[z]]
    if kx < ky:
        if ky < kz:
            m = y
        elif kx < kz:
            m = z
        else:
            m = x
    elif kx < kz:
        m = x
    elif ky < kz:
        m = z
    else:
        m = y
    a[result], a[m] = a[m], a[result]


@njit(cache=True)
def _unguarded_partition(a, keys, first, last, pivot):
    """Hoare partition of a[first:last] around the key of a[pivot]; returns the cut."""
    kp = keys[a[pivot]]
    while True:
        while keys[a[first]] < kp:
            first += 1
        last -= 1
        while kp < keys[a[last]]:
            last -= 1
        if not first < last:
            return first
        a[first], a[last] = a[last], a[first]
        first += 1


@njit(cache=True)
def _adjust_heap(a, keys, base, hole, length, value):
    """Sift the hole at `hole` down to a leaf, then push `value` up from there (libstdc++ __adjust_heap)."""
    top = hole
    child = hole
    while child < (length - 1) // 2:
        child = 2 * (child + 1)
        if keys[a[base + child]] < keys[a[base + child - 1]]:
            child -= 1
        a[base + hole] = a[base + child]
        hole = child
    if (length & 1) == 0 and child == (length - 2) // 2:
        child = 2 * (child + 1)
        a[base + hole] = a[base + child - 1]
        hole = child - 1
    parent = (hole - 1) // 2
    while hole > top and keys[a[base + parent]] < keys[value]:
        a[base + hole] = a[base + parent]
        hole = parent
        parent = (hole - 1) // 2
    a[base + hole] = value


@njit(cache=True)
def _heap_sort(a, keys, first, last):
    """libstdc++'s __partial_sort(first, last, last): make_heap, then sort_heap."""
    length = last - first
    if length >= 2:
        parent = (length - 2) // 2
        while True:
            _adjust_heap(a, keys, first, parent, length, a[first + parent])
            if parent == 0:
                break
            parent -= 1
    while length > 1:
        length -= 1
        value = a[first + length]
        a[first + length] = a[first]
        _adjust_heap(a, keys, first, 0, length, value)


@njit(cache=True)
def _introsort(a, keys):
    """The introsort loop; ranges are independent, so an explicit stack replaces the recursion."""
    n = a.shape[0]
    depth0 = 0
    while (1 << (depth0 + 1)) <= n:  # floor(log2(n))
        depth0 += 1
    stack = np.empty((2 * depth0 + 2 + 64, 3), np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, n, 2 * depth0
    sp = 1
    while sp > 0:
        sp -= 1
        first, last, depth = stack[sp, 0], stack[sp, 1], stack[sp, 2]
        while last - first > _THRESHOLD:
            if depth == 0:
                _heap_sort(a, keys, first, last)
                break
            depth -= 1
            mid = first + (last - first) // 2
            _move_median_to_first(a, keys, first, first + 1, mid, last - 1)
            cut = _unguarded_partition(a, keys, first + 1, last, first)
            stack[sp, 0], stack[sp, 1], stack[sp, 2] = cut, last, depth
            sp += 1
            last = cut


@njit(cache=True)
def _stl_sort(a, keys):
    n = a.shape[0]
    if n == 0:
        return
    _introsort(a, keys)
    if n > _THRESHOLD:
        _insertion_sort(a, keys, 0, _THRESHOLD)
        for i in range(_THRESHOLD, n):
            _unguarded_linear_insert(a, keys, i)
    else:
        _insertion_sort(a, keys, 0, n)


def stl_sort(items: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """`items` (n,) int64 indices into `keys`, reordered as `std::sort` with `keys[a] < keys[b]` does (a copy)."""
    a = np.array(items, dtype=np.int64)
    _stl_sort(a, np.ascontiguousarray(keys, dtype=np.int64))
    return a
