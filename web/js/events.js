// The "Recent events" list, newest first. Rows wrap, so a fixed max-height cut the last one in
// half: the box is sized to end on a whole row, and a note says how many more scroll below.

export class EventList {
  /** list: the <ul>; note: an element saying how many rows are below the visible ones. */
  constructor(list, note, { maxRows = 40, targetRem = 12 } = {}) {
    this.list = list;
    this.note = note;
    this.maxRows = maxRows;
    this.targetRem = targetRem;
    list.addEventListener("scroll", () => this.updateNote(), { passive: true });
    // Rows re-wrap when the width changes. Our own height changes are ignored (no loop), and
    // the refit waits for the next frame (no resize notification inside the observer).
    let width = null;
    new ResizeObserver(([entry]) => {
      if (entry.contentRect.width === width) return;
      width = entry.contentRect.width;
      requestAnimationFrame(() => this.fit());
    }).observe(list);
  }

  add(li) {
    this.list.prepend(li);
    while (this.list.children.length > this.maxRows) this.list.lastElementChild.remove();
    this.fit();
  }

  /** Height: down to the bottom of the last row ending within targetRem (at least one row). */
  fit() {
    const rem = parseFloat(getComputedStyle(document.documentElement).fontSize) || 16;
    const target = this.targetRem * rem;
    const top = this.list.getBoundingClientRect().top - this.list.scrollTop;
    let height = null;
    for (const li of this.list.children) {
      const bottom = li.getBoundingClientRect().bottom - top;
      if (height !== null && bottom > target) break;
      height = bottom;
    }
    const all = this.list.lastElementChild;
    const fitsAll = !all || all.getBoundingClientRect().bottom - top <= target;
    this.list.style.maxHeight = fitsAll ? "" : `${height}px`;
    this.updateNote();
  }

  updateNote() {
    const box = this.list.getBoundingClientRect();
    const below = [...this.list.children]
      .filter((li) => li.getBoundingClientRect().bottom > box.bottom + 0.5).length;
    this.list.classList.toggle("more", below > 0);
    this.note.textContent = below ? `${below} older below: scroll the list.` : "";
    this.note.classList.toggle("hidden", below === 0);
  }
}
