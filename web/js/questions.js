// Robot pull: the open questions (three at a time) with Yes / No / Skip.
// Keyboard: 1/2/3 select a question, y / n / s answer the selected one (default: the first).
import { esc } from "./api.js";

const ANSWERS = [
  ["yes", "Yes", "y", "ok"],
  ["no", "No", "n", "bad"],
  ["skip", "Skip", "s", ""],
];

export class QuestionList {
  /** onAnswer(question, answer) -> Promise; rejected promises keep the question listed. */
  constructor(root, { onAnswer, enabled = true } = {}) {
    this.root = root;
    this.onAnswer = onAnswer;
    this.enabled = enabled;
    this.questions = [];
    this.selectedId = null;
    this.busy = new Set();
    this.list = document.createElement("ol");
    this.list.className = "questions";
    this.list.setAttribute("aria-label", "Questions from the robot");
    this.empty = document.createElement("p");
    this.empty.className = "muted";
    root.append(this.list, this.empty);
    this.render();
  }

  setEnabled(enabled, reason = "") {
    this.enabled = enabled;
    this.disabledReason = reason;
    this.render();
  }

  set(questions) {
    this.questions = questions || [];
    if (!this.questions.some((q) => q.id === this.selectedId)) {
      this.selectedId = this.questions.length ? this.questions[0].id : null;
    }
    this.render();
  }

  render() {
    const hadFocus = this.root.contains(document.activeElement);
    const focusedId = document.activeElement?.closest?.("li")?.dataset.qid;
    this.list.replaceChildren();
    this.questions.forEach((q, i) => {
      const li = document.createElement("li");
      li.dataset.qid = q.id;
      li.tabIndex = -1;
      li.classList.toggle("selected", q.id === this.selectedId);
      li.setAttribute("aria-selected", String(q.id === this.selectedId));
      const buttons = ANSWERS.map(
        ([value, label, key, cls]) =>
          `<button type="button" class="${cls}" data-answer="${value}" aria-keyshortcuts="${key}"` +
          ` ${this.enabled && !this.busy.has(q.id) ? "" : "disabled"}>${label} <kbd>${key}</kbd></button>`,
      ).join("");
      li.innerHTML =
        `<span class="qnum">${i + 1}</span><span class="qtext">${esc(q.text)}</span>` +
        `<span class="buttons">${buttons}</span>`;
      li.addEventListener("click", (ev) => {
        const btn = ev.target.closest("button[data-answer]");
        this.select(q.id, false);
        if (btn) this.answer(q.id, btn.dataset.answer);
      });
      this.list.append(li);
    });
    this.empty.textContent = !this.enabled
      ? this.disabledReason || "Questions are off in this condition."
      : this.questions.length
        ? ""
        : "No questions right now.";
    if (hadFocus) {
      const target = this.list.querySelector(`li[data-qid="${CSS.escape(focusedId || this.selectedId || "")}"]`)
        || this.list.querySelector("li.selected");
      target?.focus();
    }
  }

  select(id, focus = true) {
    this.selectedId = id;
    for (const li of this.list.children) {
      const on = li.dataset.qid === id;
      li.classList.toggle("selected", on);
      li.setAttribute("aria-selected", String(on));
      if (on && focus) li.focus();
    }
  }

  async answer(id, value) {
    const q = this.questions.find((x) => x.id === id);
    if (!q || !this.enabled || this.busy.has(id)) return;
    this.busy.add(id);
    this.render();
    try {
      await this.onAnswer(q, value);
      // Answered: it leaves the list now; the server's next "questions" message brings the next.
      this.questions = this.questions.filter((x) => x.id !== id);
      if (this.selectedId === id) this.selectedId = this.questions[0]?.id ?? null;
    } catch {
      // onAnswer showed the error; the question stays so it can be answered again.
    } finally {
      this.busy.delete(id);
      this.render();
    }
  }

  /** Keyboard shortcuts; ignored while typing in a field or when a dialog is open. */
  handleKey(ev) {
    if (ev.ctrlKey || ev.metaKey || ev.altKey) return false;
    const t = ev.target;
    if (t && (t.tagName === "INPUT" || t.tagName === "SELECT" || t.tagName === "TEXTAREA")) return false;
    const k = ev.key.toLowerCase();
    if (["1", "2", "3"].includes(k)) {
      const q = this.questions[Number(k) - 1];
      if (q) this.select(q.id, true);
      return Boolean(q);
    }
    const answer = { y: "yes", n: "no", s: "skip" }[k];
    if (answer && this.selectedId) {
      this.answer(this.selectedId, answer);
      return true;
    }
    return false;
  }
}
